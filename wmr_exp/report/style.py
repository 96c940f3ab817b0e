"""One look for every figure: paper column width, 8 pt fonts, a fixed colour per controller."""

from __future__ import annotations

import colorsys
import functools

import matplotlib

matplotlib.use("Agg")  # no display; set before pyplot is imported anywhere in the report

import matplotlib.colors as mcolors
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from . import pdf_fonts  # noqa: E402

pdf_fonts.install()  # each font subset once per glyph set, not once per PDF

COLUMN = 3.5  # in, one column of a two-column paper
PAGE = 7.16  # in, both columns

RC = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "legend.frameon": False,
    "legend.handlelength": 1.8,
    "lines.linewidth": 1.0,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "axes.grid": True,
    "grid.linewidth": 0.4,
    "grid.alpha": 0.35,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": 100,
    "savefig.dpi": 200,
    "savefig.bbox": None,  # constrained layout already fits everything; "tight" would cost a second draw
    "pdf.fonttype": 42,  # TrueType in PDFs: editable text, accepted by publishers
    "svg.fonttype": "none",
    "svg.hashsalt": "wmr_exp",  # element ids from the content only: the same figure gives the same SVG
    "mathtext.fontset": "dejavusans",
}

# Fixed colours (colour-blind safe Okabe-Ito) for the controllers the project ships; others take
# the remaining ones in name order, so a controller keeps its colour in every figure of a report.
FIXED = {
    "actor_critic": "#0072B2",
    "pd": "#D55E00",
    "lqr": "#009E73",
    "actor_critic_plus": "#CC79A7",
    "mlp_actor_critic": "#E69F00",
    "pd_tuned": "#882255",  # wine: apart from pd's vermilion and from actor_critic's light shades
}
# yellow last: on white it is the hardest to see
SPARE = ("#56B4E9", "#44AA99", "#999999", "#000000", "#F0E442")

REFERENCE = dict(color="0.15", linestyle=(0, (4, 2)), linewidth=0.9)  # reference / desired signals
OPTIMUM = dict(color="0.15", linestyle=(0, (1, 1.5)), linewidth=1.0)  # W*
PAPER = dict(color="#999999", linestyle=(0, (5, 1.5, 1, 1.5)), linewidth=0.9)  # values the paper reports
EXPLORE = dict(color="0.85", alpha=0.6, linewidth=0)  # exploration window


def styled(fn):
    """Run fn (which makes and saves figures) under the report's rcParams, leaving the global ones alone."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with plt.rc_context(RC):
            return fn(*args, **kwargs)

    return wrapper


def controller_colors(names) -> dict[str, str]:
    out, spare = {}, iter(SPARE)
    for n in sorted(set(names)):
        out[n] = FIXED.get(n) or next(spare, "#777777")
    return out


def shades(color: str, n: int) -> list[str]:
    """n shades of one colour, dark to light, for several conditions of one controller; the one
    nearest the colour's own lightness is the colour itself, so a controller's colour in this
    report is the colour it has in every other (a shaded condition ran into another controller's
    colour: pd's darkest shade next to pd_tuned's)."""
    if n <= 1:
        return [color]
    h, l, s = colorsys.rgb_to_hls(*mcolors.to_rgb(color))
    lo, hi = max(0.18, l - 0.2), min(0.78, l + 0.25)
    out = [mcolors.to_hex(colorsys.hls_to_rgb(h, lo + (hi - lo) * i / (n - 1), s)) for i in range(n)]
    out[min(range(n), key=lambda i: abs(lo + (hi - lo) * i / (n - 1) - l))] = mcolors.to_hex(mcolors.to_rgb(color))
    return out


def figure(height: float, *, width: float = COLUMN, nrows: int = 1, ncols: int = 1, sharex=True, **kw):
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, height), sharex=sharex, squeeze=False,
                             layout="constrained", **kw)
    fig.get_layout_engine().set(h_pad=0.02, w_pad=0.02, hspace=0.02, wspace=0.02)
    for ax in axes.ravel():
        # matplotlib's own locator, but at least three ticks: a short panel from −0.9 to 1 had
        # only 0 and 1 (a log scale, set later, brings its own locator)
        ax.yaxis.set_major_locator(MaxNLocator(nbins="auto", steps=[1, 2, 2.5, 5, 10], min_n_ticks=3))
    return fig, axes


def save(fig, stem, formats) -> list[str]:
    """Write fig as stem.<fmt> for each format; returns the file names."""
    names = []
    for fmt in formats:
        path = stem.with_suffix(f".{fmt}")
        fig.savefig(path, format=fmt, metadata=_metadata(fmt))
        names.append(path.name)
    plt.close(fig)
    return names


def _metadata(fmt):
    # fixed metadata: rebuilding a report from the same runs gives the same vector files
    if fmt == "pdf":
        return {"CreationDate": None, "ModDate": None, "Producer": None}
    if fmt == "svg":
        return {"Date": None}
    if fmt == "png":
        return {"Software": None}
    return None
