"""The static HTML page of an evaluation: tables, claims, plots and side-by-side samples, and it
renders in a real headless browser without console errors."""

import json
import re
import shutil
import sys

import pytest
from PIL import Image

from browser import chrome, console_errors, images_loaded
from sgm.eval.html import eval_page, markdown_to_html


@pytest.fixture(scope="module")
def evaluated(tiny_synth, tiny_erd, tiny_ckpts, tmp_path_factory):
    """``sgm-eval ... html=true`` (in this process): the evaluation and its page."""
    from hydra.core.global_hydra import GlobalHydra

    from sgm.cli.eval import main

    out = tmp_path_factory.mktemp("html_eval") / "eval"
    argv = ["sgm-eval", f"ckpt={tiny_ckpts['FullModelMG']}", f"data.root={tiny_synth}", f"erd.path={tiny_erd}",
            f"out={out}", "splits=[test]", "num_samples=2", "max_windows=6", "reference_windows=48",
            "progress=false", "collision.stride=4", "name=FullModelMG", "html=true", "html_samples=1"]
    mp = pytest.MonkeyPatch()
    mp.setattr(sys, "argv", argv)
    GlobalHydra.instance().clear()
    try:
        main()
    finally:
        mp.undo()
        GlobalHydra.instance().clear()
    page = (out / "html" / "index.html").read_text()
    assert "<title>Evaluation: FullModelMG</title>" in page
    assert sorted(p.name for p in (out / "html" / "assets").iterdir()) == ["plots.png", "sample_0_FullModelMG.gif",
                                                                          "sample_0_GT.gif"]
    return out


def test_markdown_subset_to_html():
    md = ("### test (6 windows)\n\n| run | FID <ave> |\n|---|---|\n| `a` | **1.0** |\n\n- one\n- two\n\n"
          "a paragraph\nover two lines with [a link](x.html)\n![plot](p.png)\n")
    h = markdown_to_html(md)
    assert h.startswith("<h4>test (6 windows)</h4>")
    assert "<th>FID &lt;ave&gt;</th>" in h and "<td><code>a</code></td><td><strong>1.0</strong></td>" in h
    assert "<ul><li>one</li><li>two</li></ul>" in h and "<p>a paragraph over two lines with <a href=\"x.html\">a link</a></p>" in h
    assert "p.png" not in h and "---" not in h


def test_eval_page_has_tables_claims_plots_and_samples(evaluated, tmp_path):
    ev = tmp_path / "eval"
    shutil.copytree(evaluated, ev)
    res = json.loads((ev / "results.json").read_text())
    res["claims"] = [{"claim": "FID ave below 2x GT", "value": 1.5, "interval": [1.2, 1.9], "holds": True}]
    (ev / "results.json").write_text(json.dumps(res))
    page = eval_page(ev, samples=2)
    assert page == ev / "html" / "index.html"
    h = page.read_text()
    assert "<title>Evaluation: FullModelMG</title>" in h
    gen = res["splits"]["test"]["generated"]
    assert f"<td>FullModelMG</td><td>{gen['motion_fid']['short']:.1f}</td>" in h  # the paper's table, as results.md
    assert "<td>FID ave below 2x GT</td><td>1.5</td><td>[1.2, 1.9]</td><td>true</td>" in h
    srcs = re.findall(r'<img src="([^"]+)"', h)
    assert "assets/plots.png" in srcs
    gifs = [s for s in srcs if s.endswith(".gif")]
    # side by side: per condition the model's sample and the real motion, same conditions
    assert sorted(gifs) == sorted(f"assets/sample_{w}_{m}.gif" for w in range(2) for m in ("FullModelMG", "GT"))
    for s in srcs:
        assert (page.parent / s).is_file()
        assert not re.match(r"^(https?:)?//", s)  # nothing from elsewhere
    assert "http://" not in h and "https://" not in h
    im = Image.open(page.parent / gifs[0])
    assert im.n_frames > 1
    # no results.json: one clear error
    with pytest.raises(FileNotFoundError, match="not an sgm-eval folder"):
        eval_page(tmp_path / "nothing")


def test_sgm_report_html_cli_and_page_renders_in_the_browser(evaluated, tmp_path, monkeypatch, capsys):
    from sgm.cli.sweep import report_main

    out = tmp_path / "page"
    monkeypatch.setattr(sys, "argv", ["sgm-report", "--html", str(evaluated), "--out", str(out), "--samples", "2"])
    report_main()
    assert f"HTML page -> {out / 'index.html'}" in capsys.readouterr().err
    monkeypatch.setattr(sys, "argv", ["sgm-report", "--html", str(evaluated), "--samples", "-1"])
    with pytest.raises(SystemExit) as e:
        report_main()
    assert e.value.code == 2 and capsys.readouterr().err.startswith("sgm-report: error: --samples -1")
    with chrome() as d:
        d.get((out / "index.html").as_uri())
        assert d.title == "Evaluation: FullModelMG"
        imgs = images_loaded(d)
        assert len(imgs) == 5 and all(ok for _, ok in imgs), imgs
        widths = d.execute_script("return Array.from(document.querySelectorAll('.samples img')).map(i => i.width)")
        assert widths == [192] * 4
        assert console_errors(d) == []
