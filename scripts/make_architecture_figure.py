"""Figure for docs/architecture.md: the parts of the library and their import arrows.

Reads the source with ``ast`` through ``tests/architecture/test_layout.py`` (nothing of the
library is imported), whose ``PARTS`` gives the order the arrows may run in. Each box is a
part (``pipeline/<part>``, ``stages/``, and the consumers ``bench/``, ``scripts/``,
``tests/``); an arrow A -> B means a
module of A imports a module of B (a function's lazy import counts too), labelled with the
number of such module-to-module imports. A part's height is the length of its longest chain
of arrows down to ``core``.

    python scripts/make_architecture_figure.py            # -> docs/img/architecture.png
    python scripts/make_architecture_figure.py --print    # the part-level arrows as text
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch, Rectangle  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
# the layout test owns the order of the parts and the reading of the imports
from tests.architecture.test_layout import LIBRARY, PARTS, import_graph  # noqa: E402

CONSUMERS = ("bench", "scripts", "tests")


def part_of(module: str) -> str | None:
    """The part a module belongs to (``None`` for ``pipeline`` itself and its ``__main__``)."""
    bits = module.split(".")
    if bits[0] in CONSUMERS or bits[0] == "stages":
        return bits[0]
    return bits[1] if len(bits) > 1 and bits[1] in PARTS else None


def part_graph() -> Counter:
    """(importing part, imported part) -> number of module-to-module imports between them."""
    _, edges, _ = import_graph(LIBRARY + CONSUMERS)
    arrows: Counter = Counter()
    for name, targets in edges.items():
        a = part_of(name)
        for target in targets:
            b = part_of(target)
            if a and b and a != b:
                arrows[(a, b)] += 1
    return arrows


def against_rules(a: str, b: str) -> bool:
    """Whether an arrow between two parts breaks a rule of test_layout.py: a part of the
    library imports ``stages`` or a part after it in ``PARTS``."""
    if a in CONSUMERS or a == "stages":
        return False
    return b == "stages" or PARTS.index(b) > PARTS.index(a)


def levels(nodes, arrows) -> dict[str, int]:
    """The longest chain of arrows from each part down to a part that imports nothing."""
    out: dict[str, int] = {}

    def depth(n, seen=()):
        if n in out:
            return out[n]
        if n in seen:
            raise SystemExit(f"import circle through {n}")
        below = [b for (a, b) in arrows if a == n]
        out[n] = 1 + max((depth(b, seen + (n,)) for b in below), default=-1)
        return out[n]

    for n in nodes:
        depth(n)
    return out


COLOURS = {"core": "#d9d9d9", "geometry": "#c6dbef", "io": "#c6dbef", "catalogue": "#c7e9c0",
           "science": "#c7e9c0", "correct": "#fdd0a2", "detect": "#fdd0a2",
           "resect": "#fdd0a2", "identify": "#fdd0a2", "simulate": "#dadaeb",
           "evaluate": "#dadaeb", "run": "#fcbba1", "cli": "#fcbba1", "stages": "#fee391"}
BLUE, GOLD, RED = "#1f4e79", "#b8860b", "#d62728"


def layout(nodes, arrows) -> dict[str, tuple[float, float]]:
    """Rows by :func:`levels`; within a row, parts ordered by the mean position of what they
    import (a few barycentre sweeps, starting from the order of PARTS)."""
    level = levels(nodes, arrows)
    rows: dict[int, list[str]] = {}
    for n in nodes:
        rows.setdefault(level[n], []).append(n)
    x: dict[str, float] = {}

    def place(lv):
        names = rows[lv]
        for i, n in enumerate(names):
            x[n] = (i - (len(names) - 1) / 2) * 2.6

    for lv in sorted(rows):
        if lv:
            def centre(n):
                below = [x[b] for (a, b) in arrows if a == n and b in x]
                return sum(below) / len(below) if below else 0.0
            rows[lv].sort(key=lambda n: (centre(n), nodes.index(n)))
        place(lv)
    return {n: (x[n], level[n] * 1.5) for n in nodes}


def draw_graph(ax, nodes, arrows, pos) -> None:
    bw, bh = 1.7, 0.5
    for n in nodes:
        x, y = pos[n]
        ax.add_patch(FancyBboxPatch((x - bw / 2, y - bh / 2), bw, bh,
                                    boxstyle="round,pad=0.04,rounding_size=0.12",
                                    fc=COLOURS.get(n, "#f0f0f0"), ec="#333333", lw=1.0,
                                    zorder=3))
        ax.text(x, y, n + ("/" if n == "stages" else ""), ha="center", va="center",
                fontsize=10, zorder=4, family="monospace", weight="bold")
    # each arrow leaves the bottom edge of its box and enters the top edge of its target, the
    # ports spread along the edge in the order of the other ends' x
    out_ports, in_ports = {}, {}
    for n in nodes:
        outs = sorted((b for (a, b) in arrows if a == n), key=lambda b: (pos[b][0], b))
        ins = sorted((a for (a, b) in arrows if b == n), key=lambda a: (pos[a][0], a))
        for i, b in enumerate(outs):
            out_ports[(n, b)] = pos[n][0] + (i + 1) / (len(outs) + 1) * bw * 0.9 - bw * 0.45
        for i, a in enumerate(ins):
            in_ports[(a, n)] = pos[n][0] + (i + 1) / (len(ins) + 1) * bw * 0.9 - bw * 0.45
    for (a, b), count in sorted(arrows.items()):
        colour = RED if against_rules(a, b) else (GOLD if a == "stages" else BLUE)
        x0, y0 = out_ports[(a, b)], pos[a][1] - bh / 2 - 0.04
        x1, y1 = in_ports[(a, b)], pos[b][1] + bh / 2 + 0.04
        if y1 >= y0:  # same row (or upwards): round the side
            y0, y1 = pos[a][1] + bh / 2, pos[b][1] + bh / 2
        rad = 0.0 if abs(pos[a][1] - pos[b][1]) < 1.6 else 0.12 * (1 if x1 < x0 else -1)
        ax.add_patch(FancyArrowPatch((x0, y0), (x1, y1), connectionstyle=f"arc3,rad={rad}",
                                     arrowstyle="-|>", mutation_scale=8, color=colour,
                                     lw=0.5 + 0.22 * min(count, 8), alpha=0.8,
                                     shrinkA=0, shrinkB=0, zorder=2))
    xs = [x for x, _ in pos.values()]
    ys = [y for _, y in pos.values()]
    ax.set_xlim(min(xs) - 1.1, max(xs) + 1.1)
    ax.set_ylim(min(ys) - 0.5, max(ys) + 0.5)
    ax.set_axis_off()
    ax.set_title("arrows: A \u2192 B, A imports B (width: number of module imports; "
                 "blue: pipeline, gold: stages/, red: against the rules)", fontsize=8)


def draw_matrix(ax, arrows) -> None:
    """Importing part (row) x imported part (column), PARTS order: the allowed arrows lie
    below the diagonal."""
    rows = list(PARTS) + ["stages"] + list(CONSUMERS)
    cols = list(PARTS) + ["stages"]
    ax.set_xlim(-0.5, len(cols) - 0.5)
    ax.set_ylim(len(rows) - 0.5, -0.5)
    for i, a in enumerate(rows):
        for j, b in enumerate(cols):
            allowed = a in CONSUMERS or (a == "stages" and b != "stages") or (
                b != "stages" and a != "stages" and j < i)
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fc="#f4f4f4" if allowed
                                   else "white", ec="#dddddd", lw=0.5))
            n = arrows.get((a, b))
            if n:
                colour = RED if against_rules(a, b) else (
                    "#777777" if a in CONSUMERS else GOLD if a == "stages" else BLUE)
                ax.text(j, i, str(n), ha="center", va="center", fontsize=7, color=colour,
                        weight="bold" if colour == RED else "normal")
    ax.axhline(len(PARTS) + 0.5, color="#999999", lw=0.8)
    ax.set_xticks(range(len(cols)), cols, rotation=90, fontsize=7, family="monospace")
    ax.set_yticks(range(len(rows)), [r + ("/" if r in ("stages",) + CONSUMERS else "")
                                     for r in rows], fontsize=7, family="monospace")
    ax.tick_params(length=0)
    ax.xaxis.tick_top()
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.set_title("module imports, row imports column\n(grey cells: allowed)", fontsize=8,
                 pad=52)


def draw(arrows: Counter, out: Path) -> None:
    nodes = [p for p in PARTS if (REPO / "pipeline" / p / "__init__.py").exists()]
    nodes.append("stages")
    extra = sorted(({a for a, _ in arrows} | {b for _, b in arrows})
                   - set(nodes) - set(CONSUMERS))
    if extra:
        raise SystemExit(f"parts outside PARTS: {extra}")
    lib_arrows = {k: v for k, v in arrows.items() if k[0] in nodes and k[1] in nodes}
    pos = layout(nodes, lib_arrows)
    fig = Figure(figsize=(15.5, 8.2), dpi=100)
    fig.suptitle("selenofix: the parts of the library and their imports "
                 "(scripts/make_architecture_figure.py)", fontsize=11)
    draw_graph(fig.add_axes((0.005, 0.02, 0.66, 0.9)), nodes, lib_arrows, pos)
    draw_matrix(fig.add_axes((0.72, 0.03, 0.27, 0.72)), arrows)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "img" / "architecture.png")
    ap.add_argument("--print", action="store_true", help="print the arrows, draw nothing")
    args = ap.parse_args(argv)
    arrows = part_graph()
    if args.print:
        for (a, b), n in sorted(arrows.items()):
            print(f"{a:>9} -> {b:<9} {n}")
        return 0
    draw(arrows, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
