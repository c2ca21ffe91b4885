"""The notebooks execute headless on the tiny benchmark, and git holds them without outputs."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

REPO = Path(__file__).resolve().parents[1]
NB = REPO / "notebooks"


def execute(name: str, env: dict[str, str], tmp_path: Path) -> nbformat.NotebookNode:
    nb = nbformat.read(NB / f"{name}.ipynb", as_version=4)
    # the kernel inherits our environment: a headless MPLBACKEND=Agg (CI sets one) would hide the
    # figures, so use the inline backend Jupyter itself uses
    env = dict(env, MPLBACKEND="module://matplotlib_inline.backend_inline")
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NB)}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    nbformat.write(nb, tmp_path / f"{name}.executed.ipynb")
    return nb


def outputs_text(nb) -> str:
    return "\n".join(o.get("text", "") + str(o.get("data", {}).get("text/plain", ""))
                     for c in nb.cells if c.cell_type == "code" for o in c.outputs)


@pytest.mark.parametrize("name", ["explore_data", "samples", "results"])
def test_committed_notebooks_have_no_outputs(name):
    nb = nbformat.read(NB / f"{name}.ipynb", as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)


def test_notebooks_match_their_builder(tmp_path):
    """The builder writes into a temporary folder (a test never rewrites tracked files)."""
    import subprocess
    import sys

    committed = {p.name: p.read_text() for p in NB.glob("*.ipynb")}
    subprocess.run([sys.executable, str(NB / "build_notebooks.py"), str(tmp_path)], check=True)
    built = {p.name: p.read_text() for p in tmp_path.glob("*.ipynb")}
    assert len(built) == 3 and built == committed


def test_explore_data_runs(tiny_synth, tmp_path):
    nb = execute("explore_data", {"SGM_DATA_ROOT": str(tiny_synth)}, tmp_path)
    text = outputs_text(nb)
    assert "train" in text and "sequences" in text and "'speed'" in text
    assert sum(1 for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})) >= 2


@pytest.fixture(scope="module")
def tiny_sweep(tiny_synth, tiny_erd, tmp_path_factory):
    from sgm.sweep import load_sweep
    from sgm.sweep.driver import run_sweep
    from helpers import write_sweep

    tmp = tmp_path_factory.mktemp("nbsweep")
    path = write_sweep(tmp, tiny_synth, tiny_erd, name="nb")
    run_sweep(load_sweep(path))
    return path, tmp / "sweep"


def test_samples_runs(tiny_synth, tiny_sweep, tmp_path):
    _, sweep_dir = tiny_sweep
    ckpt = next(sweep_dir.glob("trials/*mdpc*/checkpoints/final.ckpt"))
    nb = execute("samples", {"SGM_DATA_ROOT": str(tiny_synth), "SGM_CKPT": str(ckpt), "SGM_K": "3"}, tmp_path)
    text = outputs_text(nb)
    assert "mdpc:" in text and "mean std (m):" in text


def test_results_runs(tiny_sweep, tmp_path):
    path, sweep_dir = tiny_sweep
    nb = execute("results", {"SGM_SWEEP_FILE": str(path), "SGM_SWEEP_DIR": str(sweep_dir)}, tmp_path)
    text = outputs_text(nb)
    assert "2 completed trials" in text
    md = [o for c in nb.cells for o in c.get("outputs", []) if "text/markdown" in o.get("data", {})]
    assert md and "M+D+P+C (full)" in md[0]["data"]["text/markdown"]
