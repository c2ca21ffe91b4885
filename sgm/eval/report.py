"""What an evaluation writes beside results.json: results.md (the paper's table and the table of
what users see per split, with the counts behind them) and plots.png."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sgm.eval.columns import markdown_table, quality_table, result_rows


def results_markdown(results: dict[str, Any]) -> str:
    """results.md: per split, the paper-format table (model, GT, reference rows) and the table
    of what users see (``quality_table``), with the counts behind them."""
    K = results["num_samples"]
    q = results["settings"]["quality"]  # eval.yaml's thresholds, as the evaluation used them
    md = []
    for split, r in results["splits"].items():
        md.append(f"### {split} ({r['windows']} windows, K = {K} samples each; Motion FID reference: "
                  f"{results['reference_windows']} training windows)\n")
        md.append(markdown_table([row for row, _ in result_rows(r)]))
        md.append(quality_table(r))
        c = r.get("counts")
        if c:
            dim = max(c["feature_dim"].values())
            ok = ("> " if c["reference_exceeds_feature_dim"] else "<= ") + f"the ERD feature dimension {dim}"
            notes = [f"FID ave (N·K): {c['generated_motions']} generated motions; FID ave (N): {c['gt_motions']} "
                     f"motions per row (generated: the first of the K samples of each window), both against the "
                     f"same {c['reference_windows']} reference windows ({ok}"
                     f"{'' if c['reference_exceeds_feature_dim'] else ': rank-deficient, raise reference_windows'})"
                     + (f"; {c['gt_motions']} motions <= {dim}: the (N) rows' covariances of the longest clips are "
                        f"rank-deficient (raise max_windows)." if c["gt_motions"] <= dim else ".")]
            if c["windows_with_geometry"]:
                notes.append(f"Exact collision: a bone capsule of radius {1000 * q['bone_radius_m']:.0f} mm "
                             f"enters a box or a wall ({c['windows_with_geometry']} of {r['windows']} windows have "
                             f"stored geometry).")
            else:
                notes.append("Exact collision, below floor, skating: no stored scene geometry / floor (\"-\").")
            notes.append(f"Below floor: any joint > {100 * q['below_floor_tol_m']:.0f} cm below the floor. "
                         f"Skating: share of (ankle, step) pairs where the supporting ankle is within "
                         f"{100 * q['contact_height_m']:.0f} cm of the floor (ankle height minus "
                         f"{100 * q['ankle_offset_m']:.0f} cm) and moves horizontally faster than "
                         f"{q['skating_speed_m_s']:g} m/s. Bone spread: std over time of each bone's length, "
                         f"mean over bones.")
            if r.get("controls"):
                notes.append("Controls (the model's own samples): turned by a random yaw about the start root, and "
                             "sampled with the same latents and initial poses from another view's image (and, for a "
                             "model with the bird's-eye input, that view's obstacle field). A model that "
                             "uses the scene collides more on both than on its own rows.")
            bs = r.get("bootstrap")
            if bs:
                notes.append(f"Intervals: {bs['replicates']} bootstrap replicates over {bs['folds']} folds of whole "
                             f"{split} sequences ({bs.get('sequences', '?')} sequences): windows of one sequence overlap, "
                             f"so they are resampled together.")
            mm = r["gt"].get("diversity", {}).get("multimodal")
            if mm is not None:
                ms = mm["settings"]
                notes.append(f"GT APD: real futures of {split} windows in the same scene starting within "
                             f"{ms['start_radius_m']:g} m and {ms['pose_threshold_m']:g} m mean joint distance "
                             f"(start-aligned), over the {mm['windows_used']} of {mm['windows']} windows with >= 2 "
                             f"(mean set size {mm['mean_futures']:.1f}).")
            md.append("\n".join(notes) + "\n")
    return "\n".join(md)


def write_results(results: dict[str, Any], out_dir: str | Path) -> None:
    """results.json, results.md and plots.png into ``out_dir``, each written beside its target and
    fsync'd, then all three renamed into place: a failed write (disk full, a file-size limit)
    replaces none of the previous evaluation's files (``sgm.atomic.atomic_group``)."""
    from sgm.atomic import atomic_group, remove_stale_temps, write_json, write_text
    from sgm.safety import defuse_links

    out_dir = Path(out_dir)
    remove_stale_temps(out_dir, recursive=False, dead_only=True)  # of an evaluation killed while writing
    with atomic_group() as g:
        write_json(out_dir / "results.json", results, group=g, indent=1)
        write_text(out_dir / "results.md", defuse_links(results_markdown(results)), group=g)  # names: no script links
        plot_results(results, out_dir, group=g)


def plot_results(results: dict[str, Any], out_dir: Path, group=None) -> None:
    """plots.png (atomically; ``group``: an ``sgm.atomic.AtomicGroup`` it joins)."""
    from sgm.atomic import save_figure

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for split, r in results["splits"].items():
        curve = r["generated"]["diversity"]["traj_std_curve_m"]
        if curve:
            axes[0].plot(np.arange(1, len(curve) + 1), curve, label=split)
        for row, style in ((r["generated"], "-o"), (r["gt"], "--s")):
            pr = row["non_collision"]["per_radius"]
            axes[1].plot([int(k) for k in pr], list(pr.values()), style, label=f"{row['name']} ({split})")
    axes[0].set(xlabel="frame", ylabel="std of K trajectories (m)", title="diversity (paper Fig. 7)")
    axes[1].set(xlabel="cylinder radius (mm)", ylabel="non-collision ratio", title="non-collision per radius",
                ylim=(0, 1.02))
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, Path(out_dir) / "plots.png", group=group, dpi=110)
    plt.close(fig)
