"""What every figure the examples and the demo write must satisfy: at most 2,000 px wide, legible text.

Rasters (PNG, GIF) are measured in pixels. An SVG is measured at the size it declares (points at 96 dpi,
as a browser shows it); its smallest text is measured at that size too, so a drawing squeezed to fit by
a ``viewBox`` larger than its declared size fails when its text drops below :data:`MIN_TEXT_PX`. HTML
pages are zoomable and exempt.

Run as a script to check folders of figures::

    python -m tests.figures out/examples out/demo
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

MAX_WIDTH_PX = 2000
MIN_TEXT_PX = 9.0  # the smallest text, in pixels at the figure's size
_PX = {"pt": 96.0 / 72.0, "px": 1.0, "": 1.0, "in": 96.0}
_SIZE = re.compile(r'<svg\b[^>]*?\swidth="([\d.]+)(pt|px|in)?"[^>]*?\sheight="([\d.]+)(pt|px|in)?"', re.S)
_VIEWBOX = re.compile(r'<svg\b[^>]*?\sviewBox="([-\d.eE ,]+)"', re.S)
_FONT = re.compile(r'font-size="([\d.]+)(?:px)?"')
RASTERS = {".png", ".gif"}


def svg_size(text: str) -> tuple:
    """``(width px, height px, smallest text px)`` of an SVG at its declared size."""
    m = _SIZE.search(text)
    if m is None:
        raise ValueError("the SVG declares no width and height")
    w, h = float(m.group(1)) * _PX[m.group(2) or ""], float(m.group(3)) * _PX[m.group(4) or ""]
    scale = _PX[m.group(2) or ""]  # user units (points for Graphviz) to pixels
    vb = _VIEWBOX.search(text)
    if vb is not None:
        vw = float(re.split(r"[\s,]+", vb.group(1).strip())[2])
        scale = w / vw
    fonts = [float(f) for f in _FONT.findall(text)]
    return w, h, (min(fonts) * scale if fonts else None)


def figure_problems(path) -> list:
    """Why ``path`` breaks the rules (an empty list when it does not)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in RASTERS:
        from PIL import Image

        with Image.open(p) as im:
            width = im.size[0]
        text_px = None
    elif suffix == ".svg":
        width, _, text_px = svg_size(p.read_text(encoding="utf-8"))
    else:
        return []
    out = []
    if width > MAX_WIDTH_PX:
        out.append(f"{p.name}: {width:.0f} px wide (at most {MAX_WIDTH_PX})")
    if text_px is not None and text_px < MIN_TEXT_PX:
        out.append(f"{p.name}: text {text_px:.1f} px high (at least {MIN_TEXT_PX:g})")
    return out


def main(argv=None) -> int:
    problems = []
    for folder in argv if argv is not None else sys.argv[1:]:
        for p in sorted(Path(folder).rglob("*")):
            problems += figure_problems(p)
    print("\n".join(problems) or "every figure is at most 2000 px wide, with legible text")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
