"""Draws the real-autopilot results as an SVG bar chart: true RMS error per reference and
controller, with the autopilot's estimate error (the floor) marked on each bar.

    cd sitl && python3 -m autopilots.chart OUT.svg RESULTS.json [RESULTS.json ...]

Plain SVG written by hand (no plotting library): one group of bars per autopilot and cell.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLOURS = {"own": "#8c8c8c", "default": "#1f77b4", "pid": "#ff7f0e"}
LABELS = {"own": "autopilot's own", "default": "fxtrack default", "pid": "fxtrack pid"}
CELLS = {"gentle": "figure-8 r2 T20", "fast": "figure-8 r3 T12", "wind": "figure-8 in wind",
         "circle": "circle r2 T20", "hover": "hover"}


def chart(groups: list[tuple[str, list[dict]]]) -> str:
    """The SVG of ``groups`` (title, results rows of the bench)."""
    bar, gap, pad_l, pad_t, height = 22, 26, 60, 40, 220
    bars = [(title, r) for title, rows in groups for r in rows if "true_rms" in r]
    top = max(r["true_rms"] for _, r in bars) * 1.1
    n_groups = sum(len({r["cell"] for r in rows}) for _, rows in groups)
    width = pad_l + n_groups * (3 * bar + gap) + 200
    y = lambda v: pad_t + height - v / top * height  # noqa: E731
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{pad_t + height + 70}" '
           'font-family="DejaVu Sans, sans-serif" font-size="11">',
           f'<rect width="{width}" height="{pad_t + height + 70}" fill="white"/>',
           f'<text x="{pad_l}" y="20" font-size="13">True RMS position error (m) on real autopilot SITL; '
           'black tick: the autopilot\'s own estimate error</text>']
    for k in range(6):
        v = top * k / 5
        out.append(f'<line x1="{pad_l}" x2="{width - 200}" y1="{y(v):.1f}" y2="{y(v):.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{pad_l - 6}" y="{y(v) + 4:.1f}" text-anchor="end">{v:.2f}</text>')
    x = pad_l + gap / 2
    for title, rows in groups:
        for cell in dict.fromkeys(r["cell"] for r in rows):
            for ctl in ("own", "default", "pid"):
                r = next((r for r in rows if r["cell"] == cell and r["controller"] == ctl and "true_rms" in r), None)
                if r is not None:
                    out.append(f'<rect x="{x:.1f}" y="{y(r["true_rms"]):.1f}" width="{bar - 2}" '
                               f'height="{pad_t + height - y(r["true_rms"]):.1f}" fill="{COLOURS[ctl]}"/>')
                    out.append(f'<line x1="{x:.1f}" x2="{x + bar - 2:.1f}" y1="{y(r["est_err_rms"]):.1f}" '
                               f'y2="{y(r["est_err_rms"]):.1f}" stroke="black" stroke-width="2"/>')
                x += bar
            out.append(f'<text x="{x - 1.5 * bar:.1f}" y="{pad_t + height + 16}" text-anchor="middle">{CELLS.get(cell, cell)}</text>')
            out.append(f'<text x="{x - 1.5 * bar:.1f}" y="{pad_t + height + 30}" text-anchor="middle" fill="#555">{title}</text>')
            x += gap
    for i, ctl in enumerate(("own", "default", "pid")):
        ly = pad_t + 10 + 18 * i
        out.append(f'<rect x="{width - 185}" y="{ly}" width="12" height="12" fill="{COLOURS[ctl]}"/>')
        out.append(f'<text x="{width - 168}" y="{ly + 10}">{LABELS[ctl]}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line: OUT.svg, then results.json files (autopilot taken from the folder name:
    a name containing px4 is PX4, else ArduCopter)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2 or args[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if args and args[0] in ("-h", "--help") else 2
    groups: dict[str, list[dict]] = {}
    for p in args[1:]:
        title = "PX4 SIH" if "px4" in p.lower() else "ArduCopter"
        groups.setdefault(title, []).extend(json.loads(Path(p).read_text()))
    Path(args[0]).write_text(chart(list(groups.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
