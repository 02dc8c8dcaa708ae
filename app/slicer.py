"""3D Slicer markups (``.mrk.json``) as a centerline input.

The whole markups document is accepted as ``centerline.slicer_markups``. The first
markup of type ``Curve`` supplies the points: its ``controlPoints[].position`` in
file order, skipping points whose ``positionStatus`` is ``"undefined"`` or that
have no position. Positions are converted to millimetres (``coordinateUnits``
``mm`` or ``um``) in the LPS patient frame (DICOM's, and Slicer's default for
files): a file stored in RAS has x and y negated. Forces and positions in the
response are therefore LPS millimetres for every Slicer input, whichever frame the
file was written in.

Slicer stores only a curve's control points, not its interpolated polyline: resample
the curve densely in Slicer (Markups module, "Resample") before export, at about the
spacing of the imaging pixels.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from rodforce.errors import InputError

Finite = Annotated[float, Field(allow_inf_nan=False)]
FIELD = "centerline.slicer_markups"
UNIT_TO_MM = {"mm": 1.0, "um": 1e-3}


class SlicerControlPoint(BaseModel):
    """One control point; other keys of the file (label, orientation, ...) are ignored."""

    model_config = ConfigDict(extra="allow")
    position: list[Finite] | None = Field(None, description="3 coordinates in the file's frame")
    positionStatus: Literal["undefined", "preview", "defined"] = "defined"


class SlicerMarkup(BaseModel):
    """One markup of the document (only ``type == "Curve"`` ones are used)."""

    model_config = ConfigDict(extra="allow")
    type: str = Field(..., description="Fiducial, Line, Angle, Curve, ClosedCurve, Plane, ROI")
    coordinateSystem: Literal["LPS", "RAS"] = "LPS"
    coordinateUnits: Literal["mm", "um"] | list[str] = Field(
        "mm", description='"mm" or "um", or a DICOM code triple like ["mm", "UCUM", "millimeter"]'
    )
    controlPoints: list[SlicerControlPoint] = Field(default_factory=list)

    @field_validator("coordinateUnits")
    @classmethod
    def _units(cls, v):
        if isinstance(v, list):
            if len(v) != 3 or v[0] not in UNIT_TO_MM:
                raise ValueError("a code triple must be [unit, scheme, meaning] with unit mm or um")
        return v

    def unit_code(self) -> str:
        u = self.coordinateUnits
        return u[0] if isinstance(u, list) else u


class SlicerMarkups(BaseModel):
    """A 3D Slicer markups document, as saved in a ``.mrk.json`` file."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)
    schema_url: str | None = Field(None, alias="@schema", description="Slicer markups schema URL")
    markups: list[SlicerMarkup] = Field(..., description="The first 'Curve' markup is used")


def curve_points_lps_mm(doc: SlicerMarkups) -> tuple[list[list[float]], list[str]]:
    """Points (n, 3) of the first Curve markup in LPS mm, in file order, and warnings.

    Raises
    ------
    rodforce.errors.InputError
        On ``centerline.slicer_markups...`` when there is no Curve markup or a
        defined point does not have 3 coordinates.
    """
    index = next((i for i, m in enumerate(doc.markups) if m.type == "Curve"), None)
    if index is None:
        found = sorted({m.type for m in doc.markups}) or ["none"]
        raise InputError(f"{FIELD}.markups",
                         f"no markup of type 'Curve' (found: {', '.join(found)})")
    markup = doc.markups[index]
    scale = UNIT_TO_MM[markup.unit_code()]
    flip = -1.0 if markup.coordinateSystem == "RAS" else 1.0
    points: list[list[float]] = []
    skipped = 0
    for j, cp in enumerate(markup.controlPoints):
        if cp.positionStatus == "undefined" or cp.position is None:
            skipped += 1
            continue
        if len(cp.position) != 3:
            raise InputError(f"{FIELD}.markups[{index}].controlPoints[{j}].position",
                             f"must have 3 coordinates, got {len(cp.position)}")
        x, y, z = cp.position
        points.append([flip * x * scale, flip * y * scale, z * scale])
    warnings = []
    if skipped:
        warnings.append(f"{FIELD}: skipped {skipped} control point(s) without a defined position")
    return points, warnings
