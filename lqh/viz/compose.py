"""A figure laid out with matplotlib: the rendered panels, their captions, a title and the colour key.

:func:`compose` takes a figure description (:class:`lqh.viz.figures.Figure`:
a title, panels each with an ``image``, a ``label`` and a ``detail``, the
number of columns, and the colour scale's quantity and maximum) and returns a
:class:`matplotlib.figure.Figure`; :func:`save_png` writes it with
``savefig``.

The figure is laid out in pixels at :data:`DPI`: its size follows from the
panels and from the text, measured in its font before anything is placed, so
that each panel's picture lands pixel for pixel (``figimage``: polyscope's
anti-aliased rendering is not resampled) and no caption is clipped or runs
into another. Below the panels is the colour bar, blue to red from 0 to the
figure's largest value with its tick labels, and beside it the keys the
figure uses: grey for exactly zero, purple for negative values, the handle
and fixed points.

pyplot is not used: no window backend is chosen and no figure is kept
globally; the text is drawn with matplotlib's default style, whatever the
user's matplotlibrc says.
"""
from __future__ import annotations

from matplotlib import style
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure as MplFigure
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from lqh.viz.colours import FIXED_BLUE, HANDLE_RED, NEG_PURPLE, ZERO_GREY, jet
from lqh.viz.render import Points

DPI = 100                               # pixels per inch of the saved PNG: panel pictures are placed 1:1
PAD = 16                                # px around the figure and between panels
GAP = 6                                 # px between a panel and its caption
BAR_W, BAR_H = 420, 16                  # px, the colour bar
TEXT, SUBTEXT = "#141414", "#5a5a5a"
LINESPACING = 1.25

TITLE = dict(size=16, weight="bold")
LABEL = dict(size=12, weight="bold")
DETAIL = dict(size=11)
KEY = dict(size=11)

# the same blue-to-red that polyscope draws the panels with (lqh.viz.colours.cmap_image)
JET = ListedColormap(jet(np.linspace(0.0, 1.0, 256)), name="lqh_jet")


def _wrap(text, width, prop, renderer):
    """Greedy word wrap of ``text`` to lines at most ``width`` pixels wide in font ``prop``.

    A line's width is the sum of its words' and spaces' widths, each measured
    once (a measurement is a text layout, the slow part of composing).
    """
    def w(s):
        return renderer.get_text_width_height_descent(s, prop, ismath=False)[0]

    space = w("a a") - w("aa")
    lines, cur, cur_w = [], [], 0.0
    for word in text.split():
        ww = w(word)
        if cur and cur_w + space + ww > width:
            lines.append(" ".join(cur))
            cur, cur_w = [], 0.0
        cur_w += ww + (space if cur else 0.0)
        cur.append(word)
    if cur:
        lines.append(" ".join(cur))
    return lines


def _keys(fig):
    """Legend handles for what the figure shows besides the colour scale."""
    keys = []
    if fig.legend_zero:
        keys.append(Patch(facecolor=ZERO_GREY, edgecolor="0.35", linewidth=0.8, label="exactly 0"))
    if fig.negative:
        keys.append(Patch(facecolor=NEG_PURPLE, edgecolor="0.35", linewidth=0.8, label=f"{fig.legend} < 0"))
    points = {tuple(it.color) for p in fig.panels for it in p.items if isinstance(it, Points)}
    for colour, label in ((HANDLE_RED, "handle"), (FIXED_BLUE, "fixed")):
        if tuple(colour) in points:
            keys.append(Line2D([], [], linestyle="none", marker="o", markersize=9, markerfacecolor=colour,
                               markeredgecolor="none", label=label))
    return keys


def _opaque_rgba(img):
    img = np.asarray(img, dtype=np.uint8)
    if img.shape[2] == 4:
        return img
    return np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], axis=2)


def _ticks(vmax):
    """Round tick values in [0, vmax], 0 included (matplotlib's MaxNLocator)."""
    from matplotlib.ticker import MaxNLocator
    t = MaxNLocator(nbins=5).tick_values(0.0, vmax)
    return t[(t >= 0) & (t <= vmax * (1 + 1e-9))]


def compose(fig):
    """The matplotlib Figure of ``fig``: its title, the panels with their captions, the colour key.

    Every ``fig.panels[k].image`` is an (h, w, 3) uint8 picture of ``fig.size`` = (w, h).
    """
    with style.context("default"):
        return _compose(fig)


def _compose(fig):
    w, h = fig.size
    cols = fig.cols
    rows = (len(fig.panels) + cols - 1) // cols
    W = cols * w + (cols + 1) * PAD

    mf = MplFigure(dpi=DPI, facecolor="white")
    renderer = FigureCanvasAgg(mf).get_renderer()
    props = {k: FontProperties(**d) for k, d in (("title", TITLE), ("label", LABEL), ("detail", DETAIL),
                                                   ("key", KEY))}

    def block(lines, prop, colour):
        """A text artist of ``lines``, anchored at its top left, and its height in pixels."""
        t = mf.text(0, 0, "\n".join(lines), fontproperties=prop, color=colour, linespacing=LINESPACING,
                    ha="left", va="top", parse_math=False)
        return t, (t.get_window_extent(renderer).height if lines else 0.0)

    # measure everything first, in pixels from the top
    title, title_h = block(_wrap(fig.title, W - 2 * PAD, props["title"], renderer), props["title"], TEXT)
    captions = []
    for p in fig.panels:
        lab, lab_h = block(_wrap(p.label, w - 4, props["label"], renderer), props["label"], TEXT)
        det, det_h = block(_wrap(p.detail, w - 4, props["detail"], renderer), props["detail"], SUBTEXT)
        captions.append((lab, lab_h, det))
    caption_h = max(lab_h + 3 + det.get_window_extent(renderer).height for lab, lab_h, det in captions)
    cell_h = h + GAP + int(np.ceil(caption_h))
    top = PAD + int(np.ceil(title_h)) + PAD
    bar_label, bar_label_h = block([f"colour: {fig.legend}, from 0 to {fig.vmax:.3g}"], props["key"], TEXT)
    tick_h = 30                                 # the tick marks and their labels below the bar
    legend_top = top + rows * cell_h + (rows - 1) * PAD + PAD + 2 * GAP
    bar_top = legend_top + int(np.ceil(bar_label_h)) + 4
    H = bar_top + BAR_H + tick_h + PAD
    mf.set_size_inches(W / DPI, H / DPI)

    def fx(x):
        return x / W

    def fy(y):                                  # pixels from the top -> figure fraction from the bottom
        return 1.0 - y / H

    def rect(x, y, ww, hh):
        return [fx(x), fy(y + hh), ww / W, hh / H]

    title.set_position((fx(PAD), fy(PAD)))
    for k, (p, (lab, lab_h, det)) in enumerate(zip(fig.panels, captions)):
        r, c = divmod(k, cols)
        x = PAD + c * (w + PAD)
        y = top + r * (cell_h + PAD)
        # pixel offsets from the bottom left, no resampling (an axes with imshow per panel would
        # resample, and add an axes to lay out and draw); opaque RGBA, so that matplotlib does not
        # add an alpha channel to the picture at every draw
        mf.figimage(_opaque_rgba(p.image), xo=x, yo=H - y - h, origin="upper")
        lab.set_position((fx(x + 2), fy(y + h + GAP)))
        det.set_position((fx(x + 2), fy(y + h + GAP + lab_h + 3)))

    bar_label.set_position((fx(PAD), fy(legend_top)))
    ticks = _ticks(fig.vmax)
    tick_labels = [f"{t:g}" for t in ticks]
    # the bar starts half its first tick label in, so that label is not cut at the figure's edge
    x_bar = PAD + int(np.ceil(renderer.get_text_width_height_descent(tick_labels[0], props["key"], False)[0] / 2))
    bar_w = min(BAR_W, W - x_bar - PAD)
    cax = mf.add_axes(rect(x_bar, bar_top, bar_w, BAR_H))
    cb = mf.colorbar(ScalarMappable(Normalize(0.0, fig.vmax), JET), cax=cax, orientation="horizontal")
    cb.set_ticks(ticks, labels=tick_labels)
    cax.tick_params(labelsize=KEY["size"], length=4)
    cb.outline.set_linewidth(0.8)
    keys = _keys(fig)
    if keys:
        mf.legend(handles=keys, loc="center left", bbox_to_anchor=(fx(x_bar + bar_w + 30), fy(bar_top + BAR_H / 2)),
                  ncol=len(keys), frameon=False, prop=props["key"], handlelength=1.6, handleheight=1.1,
                  columnspacing=1.8, borderaxespad=0.0, borderpad=0.0)
    return mf


def pixel_size(mf):
    """(width, height) in pixels of the PNG that :func:`save_png` writes."""
    w, h = mf.get_size_inches() * DPI
    return int(round(w)), int(round(h))


def save_png(mf, fh):
    """Write the matplotlib Figure ``mf`` as PNG to the binary file object ``fh``."""
    with style.context("default"):
        mf.savefig(fh, format="png", dpi=DPI, facecolor="white")
