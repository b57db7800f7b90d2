"""Marker label normalisation and body-region assignment.

Real files label the same physical marker in different ways: ``Subject0005:ARIEL``, ``Male:RBAC``, ``L.Knee``.
:func:`normalise_label` strips subject prefixes and maps known synonyms onto one canonical name (the production-56
name where the marker exists there), so captures from different labs and our own generated data can be matched by
name. :func:`body_region` puts every name into one of :data:`REGIONS` so that statistics of different layouts are
comparable region by region.
"""
from __future__ import annotations

import re
from typing import Iterable

# The 56-marker set of MoCap-Solver / OpenMoCap, in their (alphabetical) order (docs/markers.md).
PRODUCTION56: tuple[str, ...] = (
    "ARIEL", "C7", "CLAV", "L4", "LANK", "LBHD", "LBSH", "LBWT", "LELB", "LFHD", "LFSH", "LFWT", "LHEL", "LHIP",
    "LIEL", "LIHAND", "LIWR", "LKNE", "LKNI", "LMT1", "LMT5", "LMWT", "LOHAND", "LOWR", "LSHN", "LTOE", "LTSH",
    "LUPA", "LWRE", "RANK", "RBHD", "RBSH", "RBWT", "RELB", "RFHD", "RFSH", "RFWT", "RHEL", "RHIP", "RIEL",
    "RIHAND", "RIWR", "RKNE", "RKNI", "RMT1", "RMT5", "RMWT", "ROHAND", "ROWR", "RSHN", "RTOE", "RTSH", "RUPA",
    "RWRE", "STRN", "T10",
)
# The Vicon production set of 53 (SFU database, squat.c3d) = production56 without L4, LTSH, RTSH.
PRODUCTION53: tuple[str, ...] = tuple(n for n in PRODUCTION56 if n not in ("L4", "LTSH", "RTSH"))

#: MoCap-Solver's waist reference markers (production56 names): kept uncorrupted by the random corruption, and the
#: markers the solver aligns on (Procrustes onto their T-pose positions).
REFERENCE_MARKERS: tuple[str, ...] = ("STRN", "L4", "RMWT", "LMWT", "RBWT", "RFWT", "LBWT", "LFWT")


def _lr(*names: str) -> tuple[str, ...]:
    return tuple(p + n for n in names for p in ("L", "R"))


# Vicon Plug-in Gait full body, 39 markers.
PLUG_IN_GAIT39: tuple[str, ...] = (
    ("LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAK")
    + _lr("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN", "ASI", "PSI", "THI", "KNE", "TIB", "ANK", "HEE", "TOE")
)
# CMU 41-marker set (labels of the CMU C3D files, e.g. 85_02.c3d).
CMU41: tuple[str, ...] = (
    ("LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAC")
    + _lr("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN", "FWT", "BWT", "THI", "KNE", "SHN", "ANK", "HEE", "TOE",
          "MT5")
)

MARKER_SETS: dict[str, tuple[str, ...]] = {
    "production56": PRODUCTION56,
    "production53": PRODUCTION53,
    "plug-in-gait39": PLUG_IN_GAIT39,
    "cmu41": CMU41,
}

# Synonyms -> canonical name. Only markers that sit on the same anatomical landmark in both conventions.
_ALIAS_BASE: dict[str, str] = {
    "BAC": "BAK",        # CMU spells Plug-in-Gait's back marker RBAC
    "FRA": "FRM",        # forearm
    "HEE": "HEL",        # heel: PiG/CMU LHEE, production LHEL
    "HEEL": "HEL",
    "ASI": "FWT",        # anterior superior iliac spine = front waist marker
    "ASIS": "FWT",
    "PSI": "BWT",        # posterior superior iliac spine = back waist marker
    "PSIS": "BWT",
    "TIB": "SHN",        # lateral shank
    "KNEE": "KNE",
    "ANKLE": "ANK",
    "ELBOW": "ELB",
}
ALIASES: dict[str, str] = {p + k: p + v for k, v in _ALIAS_BASE.items() for p in ("L", "R")}
ALIASES.update({"RBAC": "RBAK", "STERNUM": "STRN", "SACRUM": "SACR"})

REGIONS: tuple[str, ...] = ("head", "torso", "arms", "hands", "waist", "legs", "feet")
OTHER_REGION = "other"

_REGION_TABLE: dict[str, str] = {}
for _region, _names in {
    "head": ("ARIEL", "LFHD", "RFHD", "LBHD", "RBHD"),
    "torso": ("C7", "T10", "CLAV", "STRN", "RBAK", "LBAK") + _lr("FSH", "BSH", "SHO", "CLA"),
    "arms": _lr("UPA", "ELB", "IEL", "FRM"),
    "hands": _lr("IWR", "OWR", "WRE", "WRA", "WRB", "IHAND", "OHAND", "FIN"),
    "waist": ("L4", "SACR") + _lr("FWT", "MWT", "BWT", "HIP"),
    "legs": _lr("THI", "TSH", "KNE", "KNI", "SHN"),
    "feet": _lr("ANK", "HEL", "MT1", "MT5", "TOE"),
}.items():
    for _n in _names:
        _REGION_TABLE[_n] = _region

# Fallback for names outside the known sets (other labs' conventions): first whole words found anywhere in the
# upper-cased name, then short codes at the start of the name without its side prefix.
_REGION_WORDS: tuple[tuple[str, re.Pattern], ...] = tuple(
    (region, re.compile(pattern))
    for region, pattern in (
        ("hands", r"HAND|FINGER|THUMB|WRIST|KNUCKLE"),
        ("feet", r"FOOT|HEEL|ANKLE|TOE|CALC|MALL|METATARS"),
        ("legs", r"KNEE|THIGH|TIBIA|TIB|FEMUR|FEM|SHANK|FIBUL"),
        ("arms", r"ELBOW|FOREARM|UPPERARM|HUMER|RADIUS|ULNA"),
        ("waist", r"PELV|ASIS|PSIS|SACR|ILIAC|TROCH|HIP"),
        ("torso", r"SHOULDER|STERN|CLAVIC|SPINE|CHEST|SCAPUL|ACROM"),
        ("head", r"HEAD|TEMPLE|GLAB"),
    )
)
_REGION_CODES: tuple[tuple[str, re.Pattern], ...] = tuple(
    (region, re.compile(pattern))
    for region, pattern in (
        ("head", r"(F|B)?HD$"),
        ("hands", r"(FIN|WR|MCP|MC\d|HAN)"),
        ("feet", r"(TOE|HEE|HEL|ANK|MT\d|MET|CAL|CUN|MAL|FT\d)"),
        ("arms", r"(ELB|UPA|FRM|FRA|HUM|UA\d)"),
        ("legs", r"(KNE|THI|TIB|SHN|SHA|TH\d|SH\d|SK\d|KAX|KD\d)"),
        ("waist", r"(ASI|PSI|SAC|VSAC|HIP|[FBM]WT$|PEL)"),
        ("torso", r"(C7|T10|T8|CLAV|STRN|STER|XIPH|SHO|SHL|BAK|BAC|IJ$|PX$)"),
    )
)


def shared_prefix(labels) -> str:
    """The subject prefix every label shares (``'Subject:'`` in ``'Subject:ARIEL'``), or ``''``."""
    pre = {str(lab).rsplit(":", 1)[0] + ":" if ":" in str(lab) else "" for lab in labels}
    return pre.pop() if len(pre) == 1 else ""


def strip_prefix(label: str) -> str:
    """``'Subject0005:ARIEL '`` -> ``'ARIEL'``: drop everything up to the last ':' and surrounding whitespace."""
    return str(label).rsplit(":", 1)[-1].strip()


def _key(name: str) -> str:
    return re.sub(r"[\s._\-]", "", name).upper()


def normalise_label(label: str, aliases: bool = True) -> str:
    """Canonical marker name for a file label.

    Strips subject prefixes; if the label (case-insensitive, ignoring '.', '_', '-', spaces) is a known marker or a
    known synonym, returns the canonical upper-case name; otherwise returns the stripped label unchanged.
    """
    name = strip_prefix(label)
    key = _key(name)
    if aliases and key in ALIASES:
        return ALIASES[key]
    if key in _REGION_TABLE or key in PLUG_IN_GAIT39 or key in CMU41:
        return key
    return name


def normalise_labels(labels: Iterable[str], aliases: bool = True) -> list[str]:
    return [normalise_label(lab, aliases=aliases) for lab in labels]


def body_region(name: str) -> str:
    """One of :data:`REGIONS` for a (normalised or raw) marker name; ``'other'`` when nothing fits."""
    canonical = normalise_label(name)
    key = _key(canonical)
    if key in _REGION_TABLE:
        return _REGION_TABLE[key]
    # strip a side prefix ('L', 'R', 'LEFT', 'RIGHT') for the pattern search
    bare = re.sub(r"^(LEFT|RIGHT|L|R)(?=[A-Z0-9])", "", key)
    for region, pattern in _REGION_WORDS:
        if pattern.search(key):
            return region
    for candidate in (bare, key):
        for region, pattern in _REGION_CODES:
            if pattern.match(candidate):
                return region
    return OTHER_REGION


def body_regions(names: Iterable[str]) -> list[str]:
    return [body_region(n) for n in names]
