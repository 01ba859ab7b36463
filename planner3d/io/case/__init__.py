"""Recorded cases: read, validate and write the exchange format (``assets/spec/recorded-case.md``, version 1).

A recorded case is one folder (``case.json``, the marker files, optionally ``arm.json``, and the
calibration and target images of each view). ``load_case`` checks everything and reports *every*
problem at once (file, field, reason) in one ``CaseError``; ``write_case`` writes a whole case
into a temporary sibling folder, validates it by loading it back, and only then renames it into
place, refusing to replace an existing case unless asked. Cases are never modified in place.

One concern per module: ``model`` (the records, and the format's optional fields explained),
``fields`` (constants, ranges and the one-field parsers), ``parse`` (``case.json`` -> records),
``load`` (parse, then check the files a case names), ``serialise`` (records -> ``case.json``),
``write`` (the atomic save) and ``trainee`` (a rehearsal copy). The names below are the package's
interface; import them from ``planner3d.io.case``.
"""

from planner3d.io.calibration_files import FORMATS as CALIBRATION_FORMATS
from planner3d.io.case.fields import (
    CASE_FILE,
    FORMAT,
    IMAGE_KINDS,
    VERSION,
    FieldProblems,
    load_case_json,
    parse_image_path,
    parse_joint_angles,
    parse_per_view,
)
from planner3d.io.case.load import load_case, read_selections
from planner3d.io.case.model import (
    DEFAULT_JOINT_STEP_DEG,
    CArmNominal,
    CaseError,
    CaseView,
    GroundTruth,
    RecordedCase,
    ViewSelection,
    ViewTruth,
)
from planner3d.io.case.parse import parse_selection
from planner3d.io.case.serialise import case_to_json
from planner3d.io.case.trainee import TRAINEE_TITLE, trainee_copy
from planner3d.io.case.write import CaseFile, case_files, write_case

__all__ = [
    "CALIBRATION_FORMATS",
    "CASE_FILE",
    "DEFAULT_JOINT_STEP_DEG",
    "FORMAT",
    "IMAGE_KINDS",
    "TRAINEE_TITLE",
    "VERSION",
    "CArmNominal",
    "CaseError",
    "CaseFile",
    "CaseView",
    "FieldProblems",
    "GroundTruth",
    "RecordedCase",
    "ViewSelection",
    "ViewTruth",
    "case_files",
    "case_to_json",
    "load_case",
    "load_case_json",
    "parse_image_path",
    "parse_joint_angles",
    "parse_per_view",
    "parse_selection",
    "read_selections",
    "trainee_copy",
    "write_case",
]
