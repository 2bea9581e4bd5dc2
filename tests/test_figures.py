"""``lqh figures``: the paper's figures rendered headlessly (EGL in its own process), and their captions."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lqh.viz.figures as figures
from lqh.viz._font import text_mask
from lqh.app.state import read_png

ROOT = Path(__file__).resolve().parents[1]
GREY = tuple(int(round(255 * c)) for c in figures.ZERO_GREY)


def run_figures(*argv, timeout=300):
    return subprocess.run([sys.executable, "-m", "lqh", "figures", *map(str, argv)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """All six figures, rendered once for the module (about 10 s on 2 cores)."""
    out = tmp_path_factory.mktemp("figs") / "out"          # does not exist yet: its parent does
    p = run_figures("--out", out)
    assert p.returncode == 0, p.stderr
    return out, json.loads((out / "captions.json").read_text()), p


def colourful(img):
    """Pixels of a saturated colour (the colour scale), as opposed to white, grey and black."""
    img = img[..., :3].astype(int)
    return (img.max(axis=2) - img.min(axis=2)) > 60


def test_every_figure_is_written_with_its_caption(rendered):
    out, caps, p = rendered
    assert list(caps) == list(figures.FIGURES)
    for name, cap in caps.items():
        img = read_png(out / cap["file"])
        assert img.shape[:2] == (cap["height"], cap["width"]), name
        assert img.shape[0] > 300 and img.shape[1] > 1000, name
        nonwhite = np.any(img[..., :3] < 245, axis=2).mean()
        assert nonwhite > 0.12, (name, nonwhite)                  # not blank
        assert colourful(img).mean() > 0.01, name                  # the colour scale is there
        assert cap["caption"] and all(pn["label"] and pn["detail"] for pn in cap["panels"])
    readme = (out / "README.md").read_text()
    assert all(f"({name}.png)" in readme for name in figures.FIGURES)
    assert "fig6: rendering 8 panels" in p.stderr and p.stdout == ""     # progress on stderr only
    assert not list(out.glob(".*.tmp"))                                   # atomic writes leave nothing behind


def test_fig1_shows_exact_zeros_and_states_lam(rendered):
    out, caps, _ = rendered
    cap = caps["fig1"]
    assert "λ = 30" in cap["caption"] and "λ = 1" in cap["caption"]
    loc = [pn for pn in cap["panels"] if pn["kind"] == "localized"]
    assert [pn["lam"] for pn in loc] == [30.0, 30.0]
    h, b = loc
    assert h["status"] == b["status"] == "solved"
    assert h["support"] < b["support"] < cap["panels"][0]["n_vertices"]      # quasi-harmonic is narrower
    assert h["support_starts_at_x"] > b["support_starts_at_x"]
    img = read_png(out / "fig1.png")[..., :3]
    grey = np.all(img == GREY, axis=2).mean()
    assert grey > 0.05                  # the exactly-zero parts of bars (c) and (d), drawn unlit
    # in bar (c) (the third panel) the left is grey and the right end coloured
    rows = np.flatnonzero(np.all(img == GREY, axis=2).sum(axis=1) > 0.5 * img.shape[1])
    assert len(rows)
    row = img[rows[0] + 5]
    assert colourful(row[None])[0, -80:-20].any() and not colourful(row[None])[0, 40:400].any()


def test_fig6_sweeps_lam_in_both_discretizations(rendered):
    _, caps, _ = rendered
    panels = caps["fig6"]["panels"]
    assert [pn["lam"] for pn in panels] == list(figures.FIG6_PAPER_LAMS) + list(figures.FIG6_CONSISTENT_LAMS)
    for disc in ("paper", "consistent"):
        sizes = [pn["support"] for pn in panels if pn["discretization"] == disc]
        assert sizes == sorted(sizes) and sizes[0] < sizes[-1]
        assert all(pn["status"] == "solved" for pn in panels if pn["discretization"] == disc)
    assert "λ = 0.01" in panels[3]["label"] and "λ = 1e3" in panels[7]["label"]


def test_deformation_and_merge_figures_state_their_regions(rendered):
    _, caps, _ = rendered
    f2 = {pn["label"][:3]: pn for pn in caps["fig2"]["panels"]}
    assert f2["(b)"]["mode"] == "grouped" and f2["(b)"]["lam"] > 0
    assert f2["(b)"]["moved_vertices"] < 0.5 * f2["(b)"]["n_vertices"]
    assert f2["(c)"]["moved_vertices"] == f2["(c)"]["n_vertices"]          # rigid translation
    f3 = caps["fig3"]["panels"]
    assert f3[2]["fixed"] == 0 and f3[2]["moved_vertices"] < 0.5 * f3[2]["n_vertices"]
    for name in ("fig4", "fig5"):
        harm, loc = caps[name]["panels"][1:]
        assert harm["moved_source_vertices"] == harm["source_vertices"]
        assert loc["moved_source_vertices"] < 0.5 * loc["source_vertices"] and loc["lam"] > 0
        assert f"{figures.lam_txt(loc['lam'])}" in loc["detail"]


def test_only_renders_a_subset_and_keeps_other_captions(tmp_path):
    p = run_figures("--out", tmp_path, "--only", "fig6")
    assert p.returncode == 0, p.stderr
    assert sorted(x.name for x in tmp_path.glob("*.png")) == ["fig6.png"]
    caps = json.loads((tmp_path / "captions.json").read_text())
    assert list(caps) == ["fig6"]
    caps["fig1"] = {"file": "fig1.png", "title": "kept", "caption": "", "notes": [], "panels": []}
    (tmp_path / "captions.json").write_text(json.dumps(caps))
    p = run_figures("--out", tmp_path, "--only", "fig6")
    assert p.returncode == 0, p.stderr
    assert list(json.loads((tmp_path / "captions.json").read_text())) == ["fig1", "fig6"]


@pytest.mark.parametrize("kind", ["missing_parent", "file", "unknown_figure"])
def test_bad_arguments_exit_2_with_one_line(tmp_path, kind):
    args = {"missing_parent": ["--out", tmp_path / "no" / "such"],
            "file": ["--out", tmp_path / "f.txt"],
            "unknown_figure": ["--out", tmp_path / "o", "--only", "fig9"]}[kind]
    (tmp_path / "f.txt").write_text("x")
    p = run_figures(*args, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lqh: error:"), p.stderr
    assert not (tmp_path / "no").exists() and not (tmp_path / "o").exists()


# ---- in-process: the parts that need no GL ---------------------------------------

def test_fallbacks_without_the_shared_meshes(monkeypatch, tmp_path):
    monkeypatch.setenv("LQH_MESHES", str(tmp_path))
    for build in (figures.fig2, figures.fig3, figures.fig5):
        fig = build()
        assert fig.notes and "not found" in fig.notes[0]
        assert all(p.items for p in fig.panels)


def test_colour_bands():
    v = np.array([-0.5, 0.0, 0.25, 1.0, 2.0])
    s = figures.field_values(v, 1.0)
    lo, hi = figures.CMAP_RANGE
    assert lo < s[0] < s[1] < 0 <= s[2] and s[3] == s[4] == 1.0 and s[0] > lo
    img = figures.cmap_image(1060)
    idx = lambda x: int(round((x - lo) / (hi - lo) * (img.shape[1] - 1)))     # noqa: E731
    assert tuple(img[0, idx(s[1])]) == GREY
    assert tuple(img[0, idx(s[0])]) == tuple(int(round(255 * c)) for c in figures.NEG_PURPLE)
    assert tuple(img[0, -1]) == (128, 0, 0) and tuple(img[0, idx(0.0) + 1][:2]) == (0, 0)   # jet: dark red to dark blue


def test_lam_text_and_font():
    assert [figures.lam_txt(x) for x in (1e6, 1e3, 30.0, 8.5713, 0.01)] == ["1e6", "1e3", "30", "8.57", "0.01"]
    assert text_mask("λ", 1).shape == (9, 5) and text_mask("λ", 1).any()
    box = text_mask("\u2603", 1)                         # no glyph: a hollow box, not nothing
    assert box[0].all() and not box[3, 1:4].any()
