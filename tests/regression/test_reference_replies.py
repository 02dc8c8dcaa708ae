"""No answer changes unnoticed: every method's reply on 52 fixed frames, to 1e-9 relative.

The frames and the replies they had are in ``reference_replies.json.gz``
(``make_reference.py`` wrote them from the independent simulator's frames). A change
meant to alter answers regenerates the file and says so in CHANGELOG.md; any other
change must leave every number as it was. Timings (keys ending in ``_ms``) and the
search's work counters (:data:`COUNTERS`) are not answers and are skipped, and so is the
best support found so far of a size the count rule excludes (:data:`UNPROVEN`: the search
stops there once no support of that size can be chosen; the exclusion itself is
compared). Every 13th frame runs in the fast lane, the rest are ``slow``.
"""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import pytest

from tests.regression.make_reference import METHODS, reply, with_method

REFERENCE = Path(__file__).with_name("reference_replies.json.gz")
RTOL = 1e-9
ATOL = 1e-9  # mm, mN, mm²: below any digit a reply shows
# The search's own counters: how much work proving the optimum took, not the answer (a
# better incumbent or bound examines fewer supports and proves the same optimum).
COUNTERS = frozenset({"examined", "pruned", "supports_examined", "supports_pruned"})
# A size the count rule cannot pick is searched only until that is proven: its best
# support so far (and so its gap) is where the search stopped, not an optimum.
UNPROVEN = frozenset({"best_rss_mm2", "gap_mm2", "relative_gap"})


def _load() -> dict:
    with gzip.open(REFERENCE, "rt") as fh:
        return json.load(fh)


DATA = _load()


def differences(got, want, path: str = "", atol: float = ATOL) -> list[str]:
    """Where ``got`` differs from ``want`` beyond RTOL/``atol`` (timings skipped)."""
    if isinstance(want, dict):
        if not isinstance(got, dict):
            return [f"{path}: {type(got).__name__} instead of an object"]
        # a new key is a new field, not a changed answer; a missing one is
        keys = [k for k in want if not k.endswith("_ms") and k not in COUNTERS]
        if want.get("excluded_by_count_rule") and got.get("excluded_by_count_rule"):
            keys = [k for k in keys if k not in UNPROVEN]
        out = []
        for k in sorted(keys):
            if k not in got:
                out.append(f"{path}.{k}: missing")
            else:
                out += differences(got[k], want[k], f"{path}.{k}", atol)
        return out
    if isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            return [f"{path}: {got!r:.80} instead of {want!r:.80}"]
        return [d for i, (g, w) in enumerate(zip(got, want, strict=True))
                for d in differences(g, w, f"{path}[{i}]", atol)]
    if isinstance(want, float) or isinstance(got, float):
        if not isinstance(got, int | float) or isinstance(got, bool):
            return [f"{path}: {got!r} instead of {want!r}"]
        if not math.isclose(got, want, rel_tol=RTOL, abs_tol=atol):
            return [f"{path}: {got!r} instead of {want!r}"]
        return []
    return [] if got == want else [f"{path}: {got!r:.120} instead of {want!r:.120}"]


def test_the_comparison_sees_a_change() -> None:
    want = DATA["replies"]["planar-00/known"]
    got = json.loads(json.dumps(want))
    got["forces"][0]["magnitude_mN"] *= 1 + 1e-8
    got["solver"]["time_ms"] += 5.0  # a timing: not an answer
    assert differences(got, want) == [".forces[0].magnitude_mN: "
                                      f"{got['forces'][0]['magnitude_mN']!r} instead of "
                                      f"{want['forces'][0]['magnitude_mN']!r}"]


def test_only_an_excluded_sizes_incumbent_and_the_counters_are_skipped() -> None:
    want = {"by_count": [{"best_rss_mm2": 1.0, "examined": 3, "excluded_by_count_rule": False},
                         {"best_rss_mm2": 2.0, "examined": 3, "excluded_by_count_rule": True}]}
    got = json.loads(json.dumps(want))
    for entry in got["by_count"]:
        entry["best_rss_mm2"] += 0.5
        entry["examined"] += 1
    assert differences(got, want) == [".by_count[0].best_rss_mm2: 1.5 instead of 1.0"]
    got["by_count"][1]["excluded_by_count_rule"] = False
    assert len(differences(got, want)) == 3


def test_the_set_covers_every_family_and_method() -> None:
    ids = [r["id"] for r in DATA["requests"]]
    assert len(ids) >= 50
    assert {i.rsplit("-", 1)[0] for i in ids} == {"planar", "3d", "soft_tip", "three_forces",
                                                  "preshaped"}
    assert set(DATA["replies"]) == {f"{i}/{m}" for i in ids for m in METHODS}


@pytest.mark.parametrize(
    "index", [pytest.param(i, marks=() if i % 13 == 0 else pytest.mark.slow,
                           id=DATA["requests"][i]["id"])
              for i in range(len(DATA["requests"]))])
def test_replies_are_unchanged(index: int) -> None:
    req = DATA["requests"][index]
    bad = {}
    for m in METHODS:
        want = DATA["replies"][f"{req['id']}/{m}"]
        # a reply sets values below 1e-9 of its largest force to 0
        scale = max((f["magnitude_mN"] for f in want["forces"]), default=0.0)
        diff = differences(reply(with_method(req, m)), want, atol=max(ATOL, 1e-9 * scale))
        if diff:
            bad[m] = diff[:5]
    assert not bad, bad
