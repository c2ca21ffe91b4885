"""The one registry of what an evaluation reports: every column of every table (sgm-eval's
results.md, the sweep report and its CSV, the claims and intervals, the wandb table) and every
flat metric name (``<split>/<key>``, what sweeps optimise) is a :class:`Column` here.

A column knows its key, label, digits, which direction is better, which rows carry it (the
generated row, the ground truth, the scene-agnostic reference rows) and how to read it from a
row of ``results.json``. The non-collision radii are not fixed: :func:`nc_columns` expands them
from ``eval.yaml``'s ``collision.radii_mm`` (or from the radii a results file holds).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

#: The rows an evaluation adds beside the model: flat-metric prefix, label in the sweep tables.
#: (Their row names in results.json are ``sgm.metrics.reference_rows.REFERENCE_LABELS``.)
BASELINE_ROWS: dict[str, tuple[str, str]] = {
    "gt": ("gt_", "GT (real test motions)"),
    "straight_walk": ("walk_", "straight walk (scene-agnostic)"),
    "random_yaw": ("yaw_", "random yaw (scene-agnostic)"),
    "standing_still": ("still_", "standing still (scene-agnostic)"),
    "frozen_limbs": ("frozen_", "frozen limbs (real path, rigid pose)"),
}
#: flat_metrics prefixes of the reference rows
REFERENCE_PREFIX = {k: p for k, (p, _) in BASELINE_ROWS.items() if k != "gt"}
#: The model's own control rows (``sgm.metrics.controls``): flat-metric prefix, short label.
CONTROL_ROWS: dict[str, tuple[str, str]] = {"turned": ("turned_", "turned"), "other_view": ("other_view_", "other view")}

Getter = Callable[[dict[str, Any]], "float | None"]


@dataclass(frozen=True)
class Column:
    """One reported quantity.

    ``key`` is its flat name inside a split (the GT and reference rows prefix it, ``gt_fid_ave``);
    ``rows`` the row kinds that carry it: "gen" (the model), "gt", "ref" (scene-agnostic rows);
    ``get`` reads it from a results row (None: the row has no such value, the key is left out);
    ``scale`` is the display scale (bone spread: m -> mm); ``arrow`` marks its better direction
    in the sweep tables' headers; ``name`` is its name in the claims."""

    key: str
    label: str
    digits: int
    better: str | None
    get: Getter
    rows: frozenset[str] = frozenset({"gen"})
    scale: float = 1.0
    arrow: bool = False
    name: str = ""

    def header(self, arrows: bool = False, suffix: str = "") -> str:
        mark = {"lower": " ↓", "higher": " ↑"}.get(self.better or "", "") if arrows and self.arrow else ""
        return f"{self.label}{suffix}{mark}"

    def cell(self, x: float | None) -> str:
        """The value as the tables print it ("-" for a missing or non-finite one), scale applied."""
        return "-" if x is None or not math.isfinite(x) else f"{x * self.scale:.{self.digits}f}"


def _path(*keys: str, nan: bool = False) -> Getter:
    """A getter for ``row[k1][k2]...``: None where a level is missing or None; with ``nan`` a
    present container whose leaf is None gives NaN (a rank-deficient Motion FID)."""

    def get(row: dict[str, Any]) -> float | None:
        v: Any = row
        for i, k in enumerate(keys):
            if not isinstance(v, dict) or v.get(k) is None:
                return float("nan") if nan and i == len(keys) - 1 and isinstance(v, dict) else None
            v = v[k]
        return float(v)

    return get


def _traj_std_last(row: dict[str, Any]) -> float | None:
    curve = (row.get("diversity") or {}).get("traj_std_curve_m")
    return float(curve[-1]) if curve else None


GEN, GT, ALL = frozenset({"gen"}), frozenset({"gt"}), frozenset({"gen", "gt", "ref"})
EVERY = ALL | {"ctl"}  # the model's control rows carry the scene and floor columns

COLUMNS: dict[str, Column] = {c.key: c for c in [
    Column("fid_short", "FID short", 1, "lower", _path("motion_fid", "short", nan=True), name="FID short"),
    Column("fid_mid", "FID mid", 1, "lower", _path("motion_fid", "mid", nan=True), name="FID mid"),
    Column("fid_long", "FID long", 1, "lower", _path("motion_fid", "long", nan=True), name="FID long"),
    Column("fid_ave", "FID ave", 1, "lower", _path("motion_fid", "ave", nan=True), ALL, arrow=True,
           name="Motion FID ave"),
    Column("fid_k1_ave", "FID ave (N)", 1, "lower", _path("motion_fid_k1", "ave", nan=True)),
    Column("nc_ave", "NC ave", 3, "higher", _path("non_collision", "mean"), EVERY, arrow=True,
           name="non-collision ave"),
    Column("exact_collision", "exact collision", 3, "lower", _path("scene_collision", "rate"), EVERY, arrow=True,
           name="exact collision"),
    Column("box_collision", "box collision", 3, "lower", _path("scene_collision", "box_rate"), EVERY,
           name="box collision"),
    Column("walls_collision", "wall collision", 3, "lower", _path("scene_collision", "walls_rate"), EVERY),
    Column("below_floor", "below floor", 3, "lower", _path("quality", "below_floor"), EVERY, arrow=True),
    Column("foot_height", "lowest sole (m)", 3, None, _path("quality", "foot_height"), EVERY),
    Column("skating", "skating", 3, "lower", _path("quality", "skating"), EVERY, arrow=True),
    Column("starts_forward", "starts forwards", 2, None, _path("quality", "starts_forward"), EVERY),
    Column("jitter", "jitter (m/s²)", 2, None, _path("quality", "jitter"), EVERY),
    Column("start_jerk", "start jerk (m/s²)", 1, None, _path("quality", "start_jerk"), EVERY),
    Column("bone_spread", "bone spread (mm)", 1, "lower", _path("quality", "bone_len_std"), EVERY, scale=1000.0),
    Column("traj_std_last", "traj std last (m)", 2, "higher", _traj_std_last),
    Column("apd", "APD (m)", 3, None, _path("diversity", "apd")),
    Column("traj_std", "traj std (m)", 3, None, _path("diversity", "traj_std_mean_m")),
    Column("ade", "ADE (m)", 3, "lower", _path("diversity", "ade")),
    Column("fde", "FDE (m)", 3, "lower", _path("diversity", "fde")),
    Column("speed_error", "speed error (m/s)", 3, "lower", _path("diversity", "speed_error_m_s")),
    Column("apd_multimodal", "APD (m)", 3, None, _path("diversity", "multimodal", "apd"), GT),
    Column("apd_multimodal_windows", "windows", 0, None, _path("diversity", "multimodal", "windows_used"), GT),
]}


def radius_key(radius: float | str) -> str:
    r = float(radius)
    return f"{int(r) if r.is_integer() else r}"


def nc_column(radius: float | str) -> Column:
    """The non-collision ratio at one cylinder radius (mm), averaged over the thresholds."""
    rk = radius_key(radius)
    return Column(f"nc_{rk}mm", f"NC {rk}mm", 3, "higher", _path("non_collision", "per_radius", rk))


def nc_columns(radii: Iterable[float | str]) -> list[Column]:
    return [nc_column(r) for r in radii]


def radii_of_metrics(keys: Iterable[str]) -> list[str]:
    """The radii that flat metric names ``<split>/nc_<r>mm`` hold, in increasing order."""
    found = {m.group(1) for k in keys if (m := re.fullmatch(r"[^/]+/nc_([0-9.]+)mm", k))}
    return sorted(found, key=float)


def paper_columns(radii: Iterable[float | str]) -> list[Column]:
    """The paper's table: Motion FID short / mid / long / ave, non-collision per radius, ave."""
    c = COLUMNS
    return [c["fid_short"], c["fid_mid"], c["fid_long"], c["fid_ave"], *nc_columns(radii), c["nc_ave"]]


#: What a viewer of the motions notices (sweep report), beside the paper's columns; the control
#: columns say whether the row's collisions depend on the scene it was given.
QUALITY = ("exact_collision", "turned_box_collision", "other_view_box_collision", "box_collision", "below_floor",
           "foot_height", "skating", "starts_forward", "jitter", "start_jerk", "bone_spread", "traj_std_last")
#: Metrics with sequence-bootstrap replicates (intervals and claims).
INTERVALS = ("fid_short", "fid_mid", "fid_long", "fid_ave", "nc_ave", "exact_collision", "box_collision")


def column(key: str) -> Column:
    """The column of a flat key: a registry entry, or a control row's (``turned_box_collision``:
    the box collision of the model's turned samples; no getter, it is read from flat metrics)."""
    if key in COLUMNS:
        return COLUMNS[key]
    for prefix, short in CONTROL_ROWS.values():
        base = COLUMNS.get(key[len(prefix):]) if key.startswith(prefix) else None
        if base is not None and "ctl" in base.rows:
            return Column(key, f"{base.label}, {short}", base.digits, base.better, lambda row: None, frozenset(),
                          base.scale, base.arrow, f"{base.name or base.label} ({short})")
    raise KeyError(f"no column {key!r}")


def columns(keys: Sequence[str]) -> list[Column]:
    return [column(k) for k in keys]


def _row_columns(kind: str, radii: Iterable[float | str]) -> list[Column]:
    cols = [c for c in COLUMNS.values() if kind in c.rows]
    return cols + (nc_columns(radii) if kind == "gen" else [])


def flat_metrics(results: dict[str, Any]) -> dict[str, float]:
    """``evaluate`` results -> flat scalar metrics ``<split>/<key>`` (the keys sweeps optimise):
    the generated row's columns as ``<key>``, the ground truth's as ``gt_<key>``, the reference
    rows' as ``walk_<key>``, ``yaw_<key>``, ``still_<key>`` (:data:`COLUMNS` says which row carries
    which). A rank-deficient (missing) Motion FID is NaN; values a row does not have (no stored
    scene geometry, no floor, a reference row without FID) are left out."""
    out: dict[str, float] = {}
    for split, r in results["splits"].items():
        radii = list(r["generated"]["non_collision"]["per_radius"])
        rows = [("", "gen", r["generated"]), ("gt_", "gt", r["gt"])]
        rows += [(REFERENCE_PREFIX.get(n, n + "_"), "ref", row) for n, row in r.get("references", {}).items()]
        rows += [(CONTROL_ROWS[n][0], "ctl", row) for n, row in r.get("controls", {}).items()]
        for prefix, kind, row in rows:
            for c in _row_columns(kind, radii):
                v = c.get(row)
                if v is not None:
                    out[f"{split}/{prefix}{c.key}"] = v
    return out


def metric_names(splits: Iterable[str], radii: Iterable[float | str], reference_rows: Iterable[str],
                 control_rows: Iterable[str] = ()) -> set[str]:
    """Every name :func:`flat_metrics` can produce for an evaluation of ``splits`` with these
    collision radii and reference rows (known before any trial runs). Names that need a floor or
    stored scene geometry are included; a dataset without them leaves them out."""
    radii = list(radii)
    names = {c.key for c in _row_columns("gen", radii)}
    names |= {f"gt_{c.key}" for c in _row_columns("gt", radii)}
    for r in reference_rows:
        names |= {f"{REFERENCE_PREFIX.get(r, r + '_')}{c.key}" for c in _row_columns("ref", radii)}
    for r in control_rows:
        names |= {f"{CONTROL_ROWS[r][0]}{c.key}" for c in _row_columns("ctl", radii)}
    return {f"{split}/{m}" for split in splits for m in names}


def markdown_table(rows: list[dict[str, Any]], radii: Iterable[float | str] | None = None) -> str:
    """Rows of ``results.json`` in the paper's layout: Motion FID short/mid/long/ave, then the
    non-collision ratio per radius (default: the radii of the first row) and its mean. A row
    without a value shows "-" there."""
    if radii is None:
        radii = list(((rows[0].get("non_collision") or {}).get("per_radius") or {}) if rows else [])
    cols = paper_columns(radii)
    lines = ["| run | " + " | ".join(c.header() for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for r in rows:
        lines.append("| " + " | ".join([r["name"], *(c.cell(c.get(r)) for c in cols)]) + " |")
    return "\n".join(lines) + "\n"


#: results.md's table of what users see: (header, column reading the generated row, the same for
#: the GT and reference rows).
_EVAL_QUALITY: list[tuple[str, str | None, str | None]] = [
    ("FID ave (N·K)", "fid_ave", None), ("FID ave (N)", "fid_k1_ave", "fid_ave"), ("NC ave", "nc_ave", "nc_ave"),
    ("exact collision", "exact_collision", "exact_collision"), ("box collision", "box_collision", "box_collision"),
    ("below floor", "below_floor", "below_floor"), ("lowest sole (m)", "foot_height", "foot_height"),
    ("skating", "skating", "skating"), ("starts forwards", "starts_forward", "starts_forward"),
    ("bone spread (mm)", "bone_spread", "bone_spread"),
    ("jitter (m/s²)", "jitter", "jitter"), ("start jerk (m/s²)", "start_jerk", "start_jerk"), ("APD (m)", "apd", None),
]


def result_rows(split_result: dict[str, Any]) -> list[tuple[dict[str, Any], str]]:
    """A split's rows in table order with their kind: the model, its controls, GT, references."""
    return ([(split_result["generated"], "gen")] + [(r, "ctl") for r in split_result.get("controls", {}).values()]
            + [(split_result["gt"], "gt")] + [(r, "ref") for r in split_result.get("references", {}).values()])


def quality_table(split_result: dict[str, Any]) -> str:
    """One split's model, GT and reference rows as results.md's table of what users see ("-" =
    no value; the GT's APD is that of the real futures of similar starts)."""
    lines = ["| run | " + " | ".join(h for h, _, _ in _EVAL_QUALITY) + " |", "|---" * (len(_EVAL_QUALITY) + 1) + "|"]
    for row, kind in result_rows(split_result):
        cells = [row["name"]]
        for header, gen_key, other_key in _EVAL_QUALITY:
            key = gen_key if kind == "gen" else other_key
            if kind == "ctl" and key == "fid_ave":  # the controls' Motion FID is not computed
                key = None
            if kind == "gt" and header == "APD (m)":
                apd, n = COLUMNS["apd_multimodal"].get(row), COLUMNS["apd_multimodal_windows"].get(row)
                cells.append(COLUMNS["apd"].cell(apd) + (f" (multimodal GT, {int(n)} windows)"
                                                         if apd is not None and n is not None else ""))
                continue
            c = COLUMNS[key] if key else None
            cells.append("-" if c is None else c.cell(c.get(row)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def wandb_columns(radii: Iterable[float | str]) -> list[str]:
    """The columns of the evaluation's wandb table (split, row, then the paper's columns)."""
    return ["split", "row", *(c.key for c in paper_columns(radii))]


def wandb_rows(results: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The paper's table of every split (model and GT rows) for a ``wandb.Table``."""
    first = next(iter(results["splits"].values()))
    radii = list(first["generated"]["non_collision"]["per_radius"])
    cols = paper_columns(radii)
    data = []
    for split, r in results["splits"].items():
        for row in (r["generated"], r["gt"]):
            data.append([split, row["name"], *(c.get(row) for c in cols)])
    return wandb_columns(radii), data


def wandb_quality_rows(results: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """results.md's second table, what users see, for a ``wandb.Table``: every split's rows in
    ``quality_table``'s order (model, controls, GT, references; None where a row has no value)."""
    cols = ["split", "row", *(gen for _, gen, _ in _EVAL_QUALITY)]
    data = []
    for split, r in results["splits"].items():
        for row, kind in result_rows(r):
            cells: list[Any] = [split, row["name"]]
            for _, gen_key, other_key in _EVAL_QUALITY:
                key = gen_key if kind == "gen" else other_key
                if kind == "ctl" and key == "fid_ave":  # the controls' Motion FID is not computed
                    key = None
                if kind == "gt" and gen_key == "apd":
                    key = "apd_multimodal"
                cells.append(None if key is None else COLUMNS[key].get(row))
            data.append(cells)
    return cols, data
