"""Font subsets for the PDF copies of the figures, made once per glyph set.

matplotlib embeds each TrueType font of a PDF as a subset of the glyphs the figure uses, made by
fontTools from the full font file for every PDF: parsing DejaVu Sans and subsetting it was ~0.14 s
a font, about two thirds of drawing and saving a run page's eight figures as PNG and PDF (3.9 s).
The figures of a report use a handful of glyph sets (the same labels, digits and symbols from one
run page to the next), so the subsets are made once per (font, glyph set) and reused, and the
PDFs stay byte for byte what matplotlib writes on its own (tested): the subset's bytes are kept
as matplotlib serialises them, and handed back for that font object.

This wraps two private helpers of matplotlib's PDF/PS backends (``get_glyphs_subset``,
``font_as_file``); if a matplotlib version has them no more, or not as expected, nothing is
wrapped and the PDFs are made as before, only slower.
"""

from __future__ import annotations

import io
from collections import OrderedDict

SIZE = 512  # subsets kept (tens of kB each)

_CACHE: OrderedDict = OrderedDict()
_ORIGINAL: tuple | None = None


def install() -> bool:
    """Wrap matplotlib's subsetting with the cache (idempotent); False if it cannot be."""
    global _ORIGINAL
    if _ORIGINAL is not None:
        return True
    try:
        from fontTools.ttLib import TTFont
        from matplotlib.backends import _backend_pdf_ps as pdf_ps
        get_subset, as_file, results = pdf_ps.get_glyphs_subset, pdf_ps.font_as_file, pdf_ps.SubsetResults
        results(None, {})._as_cm  # noqa: B018  (the result type this wrapper rebuilds)
    except (ImportError, AttributeError, TypeError):
        return False

    def get_glyphs_subset(fontfile, glyphs):
        glyphs = set(glyphs)
        key = (str(fontfile), getattr(fontfile, "face_index", 0), frozenset(glyphs))
        hit = _CACHE.get(key)
        if hit is None:
            with get_subset(fontfile, glyphs) as subset:
                hit = (as_file(subset.font).getvalue(), dict(subset.glyph_index_map))
            _CACHE[key] = hit
            while len(_CACHE) > SIZE:
                _CACHE.popitem(last=False)
        else:
            _CACHE.move_to_end(key)
        data, index_map = hit
        font = TTFont(io.BytesIO(data))
        font._wmr_exp_bytes = data  # what font_as_file returns for it: the subset as first written
        return results(font, dict(index_map))._as_cm()

    def font_as_file(font):
        data = getattr(font, "_wmr_exp_bytes", None)
        return io.BytesIO(data) if data is not None else as_file(font)

    _ORIGINAL = (get_subset, as_file)
    pdf_ps.get_glyphs_subset, pdf_ps.font_as_file = get_glyphs_subset, font_as_file
    return True


def uninstall() -> None:
    """Restore matplotlib's own helpers and drop the cache."""
    global _ORIGINAL
    if _ORIGINAL is None:
        return
    from matplotlib.backends import _backend_pdf_ps as pdf_ps

    pdf_ps.get_glyphs_subset, pdf_ps.font_as_file = _ORIGINAL
    _ORIGINAL = None
    _CACHE.clear()
