"""Refresh the vendored browser libraries under ``static/vendor/`` (maintainers only).

    python app/viewer/vendor.py            # npm pack each pinned package, copy its files

The service never runs this: every asset it serves is committed, so ``/viewer``,
``/docs`` and ``/redoc`` work without internet access. This script only documents and
repeats how those files were obtained: each package is fetched with ``npm pack`` at the
pinned version, only the files listed below are copied (with the package's licence),
and ``static/vendor/VERSIONS.txt`` records name, version, tarball and its sha256.

Files are copied byte for byte except for the edits in :data:`PATCHES`, each listed in
VERSIONS.txt: a library that fetches something from the internet by itself is patched
not to, so that the pages make no request off the host.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

VENDOR = Path(__file__).resolve().parent / "static" / "vendor"

# npm package, version, folder under vendor/, {file in the tarball: name in the folder}.
PACKAGES: list[tuple[str, str, str, dict[str, str]]] = [
    # Swagger UI for /docs: the bundle and stylesheet FastAPI loads from a CDN by default.
    ("swagger-ui-dist", "5.36.0", "swagger-ui", {
        "swagger-ui-bundle.js": "swagger-ui-bundle.js",
        "swagger-ui-bundle.js.LICENSE.txt": "swagger-ui-bundle.js.LICENSE.txt",
        "swagger-ui.css": "swagger-ui.css",
        "favicon-32x32.png": "favicon-32x32.png",
        "LICENSE": "LICENSE",
        "NOTICE": "NOTICE",
    }),
    # ReDoc for /redoc: version 2, the major FastAPI's default page uses (same look).
    ("redoc", "2.5.4", "redoc", {
        "bundles/redoc.standalone.js": "redoc.standalone.js",
        "bundles/redoc.standalone.js.LICENSE.txt": "redoc.standalone.js.LICENSE.txt",
        "LICENSE": "LICENSE",
    }),
    # Plotly for the viewer: 2D and 3D plots with rotate / zoom in one file.
    ("plotly.js-dist-min", "4.3.1", "plotly", {
        "plotly.min.js": "plotly.min.js",
        "LICENSE": "LICENSE",
    }),
    # The fonts ReDoc's default page takes from Google Fonts (Montserrat, Roboto 300/400/700).
    ("@fontsource/montserrat", "5.3.0", "fonts", {
        **{f"files/montserrat-latin-{w}-normal.woff2": f"montserrat-latin-{w}-normal.woff2"
           for w in (300, 400, 700)},
        "LICENSE": "LICENSE-montserrat.txt",
    }),
    ("@fontsource/roboto", "5.3.0", "fonts", {
        **{f"files/roboto-latin-{w}-normal.woff2": f"roboto-latin-{w}-normal.woff2"
           for w in (300, 400, 700)},
        "LICENSE": "LICENSE-roboto.txt",
    }),
]

EMPTY_SVG = b"data:image/svg+xml,%3Csvg xmlns='http://www.w3.org/2000/svg' viewBox='0 0 1 1'/%3E"

# (package, name in the folder) -> [(bytes, replacement)], each found exactly once.
PATCHES: dict[tuple[str, str], list[tuple[bytes, bytes]]] = {
    # ReDoc 2 shows the Redocly logo from cdn.redoc.ly in its side bar, unconditionally
    # (no option turns it off): an empty inline image of the same size instead.
    ("redoc", "redoc.standalone.js"): [
        (b'src:"https://cdn.redoc.ly/redoc/logo-mini.svg"', b'src:"' + EMPTY_SVG + b'"'),
    ],
}

FONTS_CSS_HEAD = """\
/* Montserrat and Roboto (latin, 300/400/700) for ReDoc, served from the package instead of
   fonts.googleapis.com. Written by app/viewer/vendor.py. SIL Open Font License 1.1. */
"""


def _fonts_css() -> str:
    out = [FONTS_CSS_HEAD]
    for family in ("Montserrat", "Roboto"):
        for weight in (300, 400, 700):
            out.append(
                "@font-face {\n"
                f"  font-family: '{family}';\n  font-style: normal;\n  font-weight: {weight};\n"
                "  font-display: swap;\n"
                f"  src: url(./{family.lower()}-latin-{weight}-normal.woff2) format('woff2');\n"
                "}\n")
    return "\n".join(out)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _patched(name: str, target: str, data: bytes, notes: list[str], folder: str) -> bytes:
    for old, new in PATCHES.get((name, target), []):
        if data.count(old) != 1:
            raise ValueError(f"{name} {target}: the patch no longer applies: {old!r}")
        data = data.replace(old, new)
        notes.append(f"#   patched {folder}/{target}: {old.decode()} -> {new.decode()}")
    return data


def main() -> int:
    lines = ["# Browser libraries served from the package (no CDN): name version tarball "
             "sha256 -> folder.",
             "# Files copied from the npm tarball by app/viewer/vendor.py, unmodified except "
             "where a patch is listed."]
    with tempfile.TemporaryDirectory() as tmp:
        for name, version, folder, files in PACKAGES:
            out = subprocess.run(["npm", "pack", f"{name}@{version}", "--json",
                                  "--pack-destination", tmp],
                                 check=True, capture_output=True, text=True).stdout
            tarball = Path(tmp) / json.loads(out)[0]["filename"]
            dest = VENDOR / folder
            dest.mkdir(parents=True, exist_ok=True)
            notes: list[str] = []
            with tarfile.open(tarball) as tar:
                for member, target in files.items():
                    src = tar.extractfile(f"package/{member}")
                    if src is None:
                        raise FileNotFoundError(f"{name}: {member}")
                    (dest / target).write_bytes(_patched(name, target, src.read(), notes,
                                                         folder))
            url = f"https://registry.npmjs.org/{name}/-/{name.split('/')[-1]}-{version}.tgz"
            lines.append(f"{name} {version} {url} sha256:{_sha256(tarball)} -> {folder}/")
            lines += notes
    (VENDOR / "fonts" / "fonts.css").write_text(_fonts_css())
    (VENDOR / "VERSIONS.txt").write_text("\n".join(lines) + "\n")
    print(f"wrote {VENDOR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
