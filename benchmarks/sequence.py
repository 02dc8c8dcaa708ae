"""Sequences: single frames vs the pooled ``sequence`` vs ``causal``, on the same noisy frames.

Usage::

    python benchmarks/sequence.py [--per-scenario 3] [--frames 12] [--noise white|smooth]

Sequences of 12 frames at 15 frames/s from the independent nonlinear simulator
(:mod:`rodforce.solver.evaluation.sequences`: a wire pushed harder, advanced and withdrawn 1
mm a frame, a weak contact appearing, a tip contact lifting off, a weak third force, two
forces 18 mm apart, a soft tip, 3D), with 0.1 mm noise drawn afresh each frame (``white``;
``smooth``: a correlated ~30 mm error of 0.1 mm peak plus the white noise). Every frame goes
through the HTTP app (in-process): ``/v1/estimate`` one by one (``method: global``), and
``/v1/estimate/sequence`` with ``tracking.window_frames: 8``, centred and causal;
``sequence_own`` is the centred window with ``tracking.pool_magnitudes: false`` (positions
pooled, each frame's own magnitudes: what pooling the magnitudes adds, in the same run);
``known`` is each frame solved with the true positions given, the floor that the magnitudes'
noise alone sets. ``kalman`` is the plain baseline a user would build over the single
frames' own replies (no extra solve): Hungarian association on s with an 8 mm gate, a Kalman
filter (constant-velocity s, random-walk force, each detection's intervals as its noise) and
an RTS smoother per track (:mod:`rodforce.solver.evaluation.kalman`, its parameters chosen
on training sequences by ``benchmarks/kalman_tune.py``); its time per frame is the single
frame's plus the filter's.

Printed per mode: count right (frames whose force count is the true one), mean position
error (mm, forces of count-right frames, matched in order along the wire), relative
magnitude error (forces ≥ 50 mN, and all), 95 % coverage of the magnitude and position
intervals, track id switches (a true contact whose id changes between consecutive frames
it is found in), spurious tracks on sequences whose contacts never change, failed frames,
and the solve time per frame (the service's ``solver.time_ms``; medians); and the round
trip of ``/v1/stream`` per frame, one frame at a time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rodforce.solver.evaluation.errors import GaussianConvolved  # noqa: E402
from rodforce.solver.evaluation.kalman import (  # noqa: E402
    DEFAULT,
    PARAMS_BY_NOISE,
    KalmanParams,
    score_all_frames,
    smooth_sequence,
)
from rodforce.solver.evaluation.sequences import SCENARIOS, make_sequences  # noqa: E402

STEADY = ("held_pushed", "weak_third", "close_pair", "soft_tip", "3d")
MODES = ("single", "kalman", "sequence", "sequence_own", "causal", "known")


def _client():
    from fastapi.testclient import TestClient

    from rodforce.app.main import create_app
    from rodforce.app.settings import Settings

    app = create_app(Settings(max_time_limit_ms=60000.0))
    client = TestClient(app)
    client.__enter__()
    for _ in range(600):
        if client.get("/readyz").status_code == 200:
            return client
        time.sleep(0.1)
    raise RuntimeError("the app did not become ready")


def with_pooled_model(req: dict) -> dict:
    """``req`` with the error model pooled over its frames stated on every frame; the
    sequence modes ask for ``{"kernel": "estimate"}`` instead (:func:`run_modes`), which
    pools the same frames to the same model."""
    from rodforce.app.schemas import EstimateRequest
    from rodforce.solver.methods.noise_recording import recording_noise

    shared = {k: v for k, v in req.items() if k not in ("frames", "tracking")}
    problems = [EstimateRequest(**shared, centerline=fr["centerline"]).to_problem()
                for fr in req["frames"]]
    model = recording_noise(problems).to_request()
    model.pop("source")
    out = {**req, "frames": [{**fr, "centerline": {**fr["centerline"], "error_model": model}}
                             for fr in req["frames"]]}
    out["_estimate"] = True
    return out


def run_single(client, req: dict) -> list[dict]:
    """Each frame of a sequence request alone through ``/v1/estimate``: one reply per frame
    (``{"error": ...}`` for a failed frame)."""
    shared = {k: v for k, v in req.items() if k not in ("frames", "tracking", "_estimate")}
    out = []
    for fr in req["frames"]:
        r = client.post("/v1/estimate", json={**shared, "centerline": fr["centerline"]})
        out.append(r.json() if r.status_code == 200 else {"error": r.json()})
    return out


def kalman_replies(req: dict, single: list[dict], params: KalmanParams = DEFAULT
                   ) -> list[dict]:
    """The ``kalman`` baseline over the single frames' replies, as reply entries per frame:
    the smoothed forces (with ``track_id``) and ``solver.time_ms``, the single frame's
    time plus the filter's per frame."""
    t0 = time.perf_counter()
    dets = [None if "error" in r else r["forces"] for r in single]
    forces = smooth_sequence(dets, [fr["t_s"] for fr in req["frames"]], params)
    per_frame = (time.perf_counter() - t0) * 1e3 / max(len(single), 1)
    return [{"forces": f, "solver": {"time_ms": per_frame + (
        0.0 if "error" in r else r["solver"]["time_ms"])}}
        for f, r in zip(forces, single, strict=True)]


def run_modes(client, req: dict, true_positions: list, kalman: KalmanParams = DEFAULT
              ) -> dict[str, list[dict]]:
    """Per mode, one reply entry per frame (``{"error": ...}`` for a failed frame)."""
    shared = {k: v for k, v in req.items() if k not in ("frames", "tracking", "_estimate")}
    out: dict[str, list[dict]] = {"single": run_single(client, req)}
    out["kalman"] = kalman_replies(req, out["single"], kalman)
    # The floor: each frame with the true positions given (``known``).
    out["known"] = []
    for fr, true in zip(req["frames"], true_positions, strict=True):
        body = {**shared, "centerline": fr["centerline"], "method": "known",
                "contacts": {"known_positions_mm": [float(v) for v in true]}}
        r = client.post("/v1/estimate", json=body) if len(true) else None
        out["known"].append(r.json() if r is not None and r.status_code == 200
                            else {"forces": [], "solver": {"time_ms": 0.0}})
    out["stream_ms"] = stream_round_trips(client, req)
    frames = req["frames"]
    if req.get("_estimate"):
        frames = [{**fr, "centerline": {**fr["centerline"],
                                        "error_model": {"kernel": "estimate"}}}
                  for fr in frames]
    for mode, causal, pool in (("sequence", False, True), ("sequence_own", False, False),
                               ("causal", True, True)):
        body = {**shared, "frames": frames,
                "tracking": {"window_frames": 8, "causal": causal, "pool_magnitudes": pool}}
        r = client.post("/v1/estimate/sequence", json=body)
        if r.status_code != 200:
            raise RuntimeError(f"{mode}: HTTP {r.status_code}: {r.text[:300]}")
        out[mode] = r.json()["frames"]
    return out


def stream_round_trips(client, req: dict) -> list[float]:
    """``/v1/stream``, one frame at a time: the time (ms) from sending a frame to its
    reply, per frame (the live client's latency, WebSocket and JSON included)."""
    settings = {k: v for k, v in req.items() if k not in ("frames", "tracking", "_estimate")}
    settings["tracking"] = {"window_frames": 8, "causal": True}
    times = []
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json({"settings": settings})
        ws.receive_json()
        for fr in req["frames"]:
            t = time.perf_counter()
            ws.send_json(fr)
            ws.receive_json()
            times.append((time.perf_counter() - t) * 1e3)
        ws.send_json({"type": "end"})
        ws.receive_json()
    return times


def score(seq, replies: list[dict]) -> dict:
    """The figures of one mode on one sequence."""
    s = {"frames": 0, "count_right": 0, "failed": 0, "pos": [], "rel": [], "mag_true": [],
         "mag_cover": [], "pos_cover": [], "time_ms": [], "switches": 0, "tracks": set()}
    last_id: dict[int, int] = {}
    for fr, rep in zip(seq.frames, replies, strict=True):
        s["frames"] += 1
        if "error" in rep:
            s["failed"] += 1
            continue
        s["time_ms"].append(rep["solver"]["time_ms"])
        forces = sorted(rep["forces"], key=lambda f: f["s_mm"])
        for f in forces:
            if f.get("track_id") is not None:
                s["tracks"].add(f["track_id"])
        if len(forces) != len(fr.true_s_mm):
            continue
        s["count_right"] += 1
        for f, ts, tf, tid in zip(forces, fr.true_s_mm, fr.true_forces_mN, fr.true_track,
                                  strict=True):
            mag = float(np.linalg.norm(tf))
            s["pos"].append(abs(f["s_mm"] - ts))
            s["rel"].append(abs(f["magnitude_mN"] - mag) / mag)
            s["mag_true"].append(mag)
            lo, hi = f["ci95_range_mN"] or (np.nan, np.nan)
            s["mag_cover"].append(lo <= mag <= hi)
            if f["s_ci95_range_mm"]:
                a, b = f["s_ci95_range_mm"]
                s["pos_cover"].append(a <= ts <= b)
            if f.get("track_id") is not None:
                if int(tid) in last_id and last_id[int(tid)] != f["track_id"]:
                    s["switches"] += 1
                last_id[int(tid)] = f["track_id"]
    return s


def summarize(rows: list[tuple[str, dict]], n_true_tracks: dict) -> dict:
    frames = sum(r["frames"] for _, r in rows)
    pos = np.concatenate([r["pos"] for _, r in rows] or [[]])
    rel = np.concatenate([r["rel"] for _, r in rows] or [[]])
    mag = np.concatenate([r["mag_true"] for _, r in rows] or [[]])
    big = mag >= 50.0
    spurious = sum(max(len(r["tracks"]) - n_true_tracks[id(r)], 0)
                   for scen, r in rows if scen in STEADY)
    return {
        "count_right_%": 100.0 * sum(r["count_right"] for _, r in rows) / max(frames, 1),
        "position_mm": float(np.mean(pos)) if len(pos) else np.nan,
        "rel_ge50_%": 100.0 * float(np.mean(rel[big])) if big.any() else np.nan,
        "rel_all_%": 100.0 * float(np.mean(rel)) if len(rel) else np.nan,
        "mag_cover_%": 100.0 * float(np.mean(np.concatenate(
            [r["mag_cover"] for _, r in rows] or [[]]))),
        "pos_cover_%": 100.0 * float(np.mean(np.concatenate(
            [r["pos_cover"] for _, r in rows] or [[]]))) if any(
            r["pos_cover"] for _, r in rows) else np.nan,
        "id_switches": sum(r["switches"] for _, r in rows),
        "spurious_tracks": spurious,
        "failed": sum(r["failed"] for _, r in rows),
        "time_ms_p50": float(np.median(np.concatenate([r["time_ms"] for _, r in rows]))),
    }


def _print_counts(scen: str, seq, replies: dict) -> None:
    true = "".join(str(len(f.true_s_mm)) for f in seq.frames)
    print(f"{scen:12s} true {true}")
    for m in MODES:
        got = "".join("E" if "error" in r else str(len(r["forces"])) for r in replies[m])
        ids = [[f.get("track_id") for f in r.get("forces", [])] for r in replies[m]]
        print(f"{'':12s} {m[:4]} {got}  {ids if m != 'single' else ''}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-scenario", type=int, default=3)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--noise", choices=("white", "smooth", "gaussian30"), default="white",
                    help="gaussian30: issue 22's correlated error alone, fresh each frame "
                    "(0.1 mm RMS per coordinate, every coordinate, N(0, 1) per point "
                    "convolved with a Gaussian of σ 30 mm truncated at ±90 mm and the ends)")
    ap.add_argument("--error-model", choices=("points", "recording"), default="points",
                    help="recording: one error model pooled by REML over each sequence's "
                    "frames, stated on every single frame and the stream, and asked of the "
                    "sequence route as {kernel: estimate} (the same model)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--verbose", action="store_true", help="print each sequence's counts")
    ap.add_argument("--all-frames", action="store_true",
                    help="also print issue 22's scoring over all frames (15 mm gate)")
    args = ap.parse_args(argv)
    client = _client()
    rows: dict[str, list[tuple[str, dict]]] = {m: [] for m in MODES}
    true_tracks: dict[int, int] = {}
    stream_ms: list[float] = []
    stream_ms_2: list[float] = []  # sequences with at most two contacts
    by_scen: dict[str, dict[str, list]] = {}
    seqs, replies_of = [], {m: [] for m in MODES}  # for --all-frames
    t0 = time.perf_counter()
    for scen in args.scenarios.split(","):
        k = SCENARIOS.index(scen)
        for j, seq in enumerate(make_sequences(args.seed + 101 * k, args.per_scenario, scen,
                                               n_frames=args.frames)):
            # noise of its own per sequence: a subset of scenarios sees the same frames
            rng = np.random.default_rng([args.seed, k, j])
            if args.noise == "gaussian30":
                err = GaussianConvolved(0.1, 30.0)
                pts = [err.draw(f.sim.points_mm, f.sim.s_mm, rng) for f in seq.frames]
            else:
                pts = seq.noisy_frames(rng, noise=args.noise, sigma_mm=0.1)
            if args.noise == "smooth":
                pts = [p + rng.normal(0.0, 0.1, p.shape) for p in pts]
            req = seq.to_request(pts)
            if args.error_model == "recording":
                req = with_pooled_model(req)
            replies = run_modes(client, req, [f.true_s_mm for f in seq.frames],
                                PARAMS_BY_NOISE["white" if args.noise == "white" else "smooth"])
            seqs.append(seq)
            for m in MODES:
                replies_of[m].append(replies[m])
            if args.verbose:
                _print_counts(scen, seq, replies)
            stream_ms += replies["stream_ms"]
            if max(len(f.true_s_mm) for f in seq.frames) <= 2:
                stream_ms_2 += replies["stream_ms"]
            for m in MODES:
                sc = score(seq, replies[m])
                true_tracks[id(sc)] = seq.n_tracks
                rows[m].append((scen, sc))
                by_scen.setdefault(scen, {}).setdefault(m, []).append(sc)
    n_seq = len(rows["single"])
    print(f"# sequences: {n_seq} ({args.per_scenario} per scenario) x {args.frames} frames, "
          f"noise {args.noise} 0.1 mm, error model {args.error_model}, window 8; "
          f"{time.perf_counter() - t0:.0f} s")
    cols = ("count_right_%", "position_mm", "rel_ge50_%", "rel_all_%", "mag_cover_%",
            "pos_cover_%", "id_switches", "spurious_tracks", "failed", "time_ms_p50")
    print("| mode | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    summary = {m: summarize(rows[m], true_tracks) for m in MODES}
    for m in MODES:
        print(f"| {m} | " + " | ".join(f"{summary[m][c]:.3g}" for c in cols) + " |")
    base = summary["single"]["time_ms_p50"]  # (known: the true positions were given)
    print(f"time ratio sequence/single {summary['sequence']['time_ms_p50'] / base:.2f}, "
          f"causal/single {summary['causal']['time_ms_p50'] / base:.2f}")
    print(f"stream round trip per frame: p50 {np.median(stream_ms):.1f} ms, p90 "
          f"{np.percentile(stream_ms, 90):.1f} ms; up to two contacts p50 "
          f"{np.median(stream_ms_2) if stream_ms_2 else float('nan'):.1f} ms")
    print("\n# by scenario, " + " / ".join(MODES) + ": count right %, position, "
          "relative error")
    for scen, d in by_scen.items():
        cr = [100.0 * sum(r["count_right"] for r in d[m]) / max(sum(r["frames"] for r in d[m]), 1)
              for m in MODES]
        pe = [np.mean(np.concatenate([r["pos"] for r in d[m]] or [[]])) for m in MODES]
        rel = []
        for m in MODES:
            r_ = np.concatenate([r["rel"] for r in d[m]] or [[]])
            g_ = np.concatenate([r["mag_true"] for r in d[m]] or [[]]) >= 50.0
            rel.append(100.0 * float(np.mean(r_[g_])) if g_.any() else np.nan)
        print(f"{scen:12s} " + " / ".join(f"{v:5.1f}" for v in cr)
              + "   position mm " + " / ".join(f"{v:.2f}" for v in pe)
              + "   rel >= 50 mN % " + " / ".join(f"{v:.1f}" for v in rel))
    if args.all_frames:
        print("\n# all frames, issue 22's scoring (Hungarian on |ds| within 15 mm; a missed "
              "force counts 100 %)")
        keys = ("count_right_%", "position_mm", "rel_ge50_%", "spurious_per_frame",
                "width_ge50", "unidentifiable_ge100_%")
        print("| mode | " + " | ".join(keys) + " |")
        print("|---" * (len(keys) + 1) + "|")
        for m in MODES:
            a = score_all_frames(seqs, replies_of[m])
            print(f"| {m} | " + " | ".join(f"{a[k]:.3g}" for k in keys) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
