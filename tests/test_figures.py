"""``lqh figures``: the paper's figures rendered headlessly (EGL in its own process), and their captions."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lqh.viz.colours as colours
import lqh.viz.figures as figures
from lqh.viz.compose import compose, pixel_size, save_png

ROOT = Path(__file__).resolve().parents[1]
GREY = tuple(int(round(255 * c)) for c in colours.ZERO_GREY)


def read_png(path):
    """A PNG as (h, w, channels) uint8, read by matplotlib (not by the code that wrote it)."""
    from matplotlib.image import imread
    return np.round(imread(path) * 255).astype(np.uint8)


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
    s = colours.field_values(v, 1.0)
    lo, hi = colours.CMAP_RANGE
    assert lo < s[0] < s[1] < 0 <= s[2] and s[3] == s[4] == 1.0 and s[0] > lo
    img = colours.cmap_image(1060)
    idx = lambda x: int(round((x - lo) / (hi - lo) * (img.shape[1] - 1)))     # noqa: E731
    assert tuple(img[0, idx(s[1])]) == GREY
    assert tuple(img[0, idx(s[0])]) == tuple(int(round(255 * c)) for c in colours.NEG_PURPLE)
    assert tuple(img[0, -1]) == (128, 0, 0) and tuple(img[0, idx(0.0) + 1][:2]) == (0, 0)   # jet: dark red to dark blue


def test_lam_text():
    assert [figures.lam_txt(x) for x in (1e6, 1e3, 30.0, 8.5713, 0.01)] == ["1e6", "1e3", "30", "8.57", "0.01"]


# ---- composition with matplotlib: synthetic panel pictures, no GL -----------------

def _composed(build):
    fig = build()
    rng = np.random.default_rng(1)
    w, h = fig.size
    for p in fig.panels:
        p.image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return fig, compose(fig)


def test_composition_places_each_panel_pixel_for_pixel(tmp_path):
    fig, mf = _composed(figures.fig6)
    with open(tmp_path / "f.png", "wb") as fh:
        save_png(mf, fh)
    img = read_png(tmp_path / "f.png")
    W, H = pixel_size(mf)
    assert img.shape[:2] == (H, W)
    w, h = fig.size
    assert len(mf.images) == len(fig.panels)
    for p, im in zip(fig.panels, mf.images):
        top = H - im.oy - h
        np.testing.assert_array_equal(img[top:top + h, im.ox:im.ox + w, :3], p.image)


def _boxes_apart(a, b):
    return a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0


@pytest.mark.parametrize("name", figures.FIGURES)
def test_composition_text_is_inside_the_figure_and_overlaps_nothing(name):
    from matplotlib.text import Text
    fig, mf = _composed(figures.BUILDERS[name])
    mf.canvas.draw()
    r = mf.canvas.get_renderer()
    W, H = pixel_size(mf)
    texts = [t for t in mf.findobj(Text) if t.get_visible() and t.get_text().strip()]
    boxes = [t.get_window_extent(r) for t in texts]
    assert len(texts) >= 2 * len(fig.panels) + 3           # title, captions, bar label, tick labels
    for t, b in zip(texts, boxes):
        assert b.x0 >= 0 and b.y0 >= 0 and b.x1 <= W and b.y1 <= H, (t.get_text(), b)
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert _boxes_apart(boxes[i], boxes[j]), (texts[i].get_text(), texts[j].get_text())
    pictures = [im.get_window_extent(r) for im in mf.images]
    for t, b in zip(texts, boxes):
        assert all(_boxes_apart(b, p) for p in pictures), t.get_text()
    legend, bar = mf.legends[0].get_window_extent(r), mf.axes[0].get_tightbbox(r)
    assert _boxes_apart(legend, bar) and legend.x1 <= W


def test_colour_bar_and_keys_say_what_the_colours_mean(tmp_path):
    fig, mf = _composed(figures.fig1)
    with open(tmp_path / "f.png", "wb") as fh:
        save_png(mf, fh)
    (cax,) = mf.axes
    labels = [t.get_text() for t in cax.get_xticklabels()]
    assert labels[0] == "0" and float(labels[-1]) <= fig.vmax and len(labels) >= 3
    # the bar as drawn, along its middle row, is the panels' blue to red from 0 to vmax
    b = cax.get_window_extent()
    img = read_png(tmp_path / "f.png")
    row = img[img.shape[0] - int(round((b.y0 + b.y1) / 2)), int(np.ceil(b.x0)) + 2:int(b.x1) - 2, :3]
    t = (np.arange(row.shape[0]) + 0.5) / row.shape[0]
    assert np.abs(row / 255.0 - colours.jet(t)).max() < 0.03
    keys = [t.get_text() for t in mf.legends[0].get_texts()]
    assert keys == ["exactly 0", "u < 0", "handle", "fixed"]
    _, mf6 = _composed(figures.fig6)
    assert [t.get_text() for t in mf6.legends[0].get_texts()] == ["exactly 0", "handle"]


def test_composition_ignores_the_users_matplotlib_settings(tmp_path):
    import matplotlib
    fig, mf = _composed(figures.fig6)
    user = {"font.size": 30, "font.family": "serif", "text.color": "red", "xtick.labelsize": 4,
            "axes.edgecolor": "green", "savefig.facecolor": "black", "savefig.dpi": 40}
    with matplotlib.rc_context(user):
        with open(tmp_path / "user.png", "wb") as fh:
            save_png(compose(fig), fh)
    with open(tmp_path / "default.png", "wb") as fh:
        save_png(mf, fh)
    np.testing.assert_array_equal(read_png(tmp_path / "user.png"), read_png(tmp_path / "default.png"))
