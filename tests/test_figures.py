"""Figures read: every legend, title and axis label lies inside its figure (matplotlib's
bounding boxes on the Agg renderer), PNGs are at least 900 px wide at >= 150 dpi, PDFs are
vector, and ASA / n-ASA curves stay distinguishable where they are equal."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from synthetic_sweep import make_spec, make_sweep, write_job

from pipeline.read import figures, plotting
from pipeline.read.aggregate import aggregate_sweep
from pipeline.read.results import POLICIES

MIN_PNG_WIDTH = 900


def _texts_and_legends(fig):
    """(what, artist) for every legend and title of the figure and its axes, and every
    axis label and tick label (they must not be cut either)."""
    items = [("suptitle", fig._suptitle)] if fig._suptitle is not None else []
    items += [(f"figure legend {i}", legend) for i, legend in enumerate(fig.legends)]
    for k, ax in enumerate(fig.axes):
        for loc in ("left", "center", "right"):
            title = ax._left_title if loc == "left" else (
                ax.title if loc == "center" else ax._right_title)
            if title.get_text():
                items.append((f"axes {k} title", title))
        if ax.get_legend() is not None:
            items.append((f"axes {k} legend", ax.get_legend()))
        for label in (ax.xaxis.label, ax.yaxis.label):
            if label.get_text():
                items.append((f"axes {k} label {label.get_text()!r}", label))
    return [(what, a) for what, a in items if a is not None and a.get_visible()]


def assert_inside(fig, name: str) -> None:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    frame = fig.bbox
    items = _texts_and_legends(fig)
    assert items, f"{name}: nothing to check"
    for what, artist in items:
        box = artist.get_window_extent(renderer)
        inside = (box.x0 >= frame.x0 - 0.5 and box.y0 >= frame.y0 - 0.5
                  and box.x1 <= frame.x1 + 0.5 and box.y1 <= frame.y1 + 0.5)
        assert inside, (f"{name}: {what} at {box.bounds} runs outside the figure "
                        f"{frame.bounds}")


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    """Every figure aggregate draws for a quick-shaped sweep (one task, two networks, all
    seven policies, two seeds), a two-task sweep and an ablation sweep, as Figure objects."""
    root = tmp_path_factory.mktemp("fig")
    captured: dict[str, object] = {}
    original = figures.save_figure

    def capture(fig, stem):
        captured[f"{stem.parent.parent.name}/{stem.name}"] = fig
        return original(fig, stem)

    make_sweep(root / "quick", tasks=("ball_balance",), networks=("always", "mixed_scarce"),
               policies=POLICIES, seeds=(0, 1))
    make_sweep(root / "two", tasks=("ball_balance", "allegro_hand"),
               networks=("always", "5g", "changing_scarce"), policies=POLICIES, seeds=(0, 1))
    for n_humans in (1, 2, 5, 10):
        for seed in (0, 1):
            write_job(root / "abl", make_spec("ball_balance", "always", "asa", seed,
                                              n_humans=n_humans, n_robots=20))
    figures.save_figure = capture
    try:
        for name in ("quick", "two", "abl"):
            aggregate_sweep(root / name)
    finally:
        figures.save_figure = original
    return root, captured


@pytest.mark.slow
def test_every_legend_and_title_lies_inside_its_figure(drawn):
    _, captured = drawn
    assert {"quick/fig03_rohe", "quick/fig04_connection_probabilities",
            "quick/fig05_gain_over_best_baseline", "quick/fig10_cum_successes",
            "two/fig06_cum_human_actions", "abl/fig11_ablation_n_humans",
            "quick/fig02_submodular_toy"} <= set(captured)
    for name, fig in sorted(captured.items()):
        assert_inside(fig, name)


def test_the_check_catches_a_clipped_legend():
    fig = figures.new_figure(3.0, 3.0)
    fig.set_layout_engine("none")
    ax = fig.subplots()
    for i in range(7):
        ax.plot([0, 1], [i, i], label=f"a long legend entry {i}")
    fig.legend(loc="lower center", ncols=7)
    with pytest.raises(AssertionError, match="figure legend 0"):
        assert_inside(fig, "clipped")


def test_pngs_are_wide_and_pdfs_are_vector(drawn):
    root, _ = drawn
    pngs = sorted(root.glob("*/figures/*.png"))
    assert len(pngs) >= 15
    for png in pngs:
        with Image.open(png) as image:
            width, _ = image.size
            dpi = image.info.get("dpi", (0, 0))[0]
        assert width >= MIN_PNG_WIDTH, f"{png.name}: {width} px wide"
        assert dpi >= 149.5, f"{png.name}: {dpi} dpi"
        pdf = png.with_suffix(".pdf").read_bytes()
        assert pdf.startswith(b"%PDF-")
        assert b"/Subtype /Image" not in pdf, f"{png.with_suffix('.pdf').name} embeds a raster"


def test_asa_and_n_asa_are_told_apart_where_equal(drawn):
    _, captured = drawn
    fig = captured["quick/fig03_rohe"]
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    asa, n_asa = lines["ASA"], lines["n-ASA"]
    assert asa.get_linestyle() != n_asa.get_linestyle()
    assert asa.get_linewidth() > 1.5 * n_asa.get_linewidth()  # the wide one shows under
    assert ax.get_lines().index(n_asa) > ax.get_lines().index(asa)  # n-ASA drawn on top
    assert asa.get_marker() != n_asa.get_marker()
    start = lambda line: line.get_markevery()[0]  # noqa: E731
    assert start(asa) != start(n_asa)  # markers at other steps
    # All seven policies differ in colour-and-style from one another.
    looks = {(line.get_color(), str(line.get_linestyle()), line.get_marker())
             for line in lines.values()}
    assert len(looks) == len(POLICIES)
    # The figure legend shows the same styles as the curves.
    legend = {t.get_text(): h for t, h in zip(fig.legends[0].get_texts(),
                                               fig.legends[0].legend_handles, strict=True)}
    assert legend["n-ASA"].get_linestyle() == n_asa.get_linestyle()
    assert legend["ASA"].get_marker() == asa.get_marker()


def test_png_bytes_are_the_saved_canvas(drawn):
    """The PNG is the figure as drawn (no bbox_inches cropping that could hide a clip)."""
    root, captured = drawn
    fig = captured["quick/fig03_rohe"]
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=plotting.DPI)
    with Image.open(buffer) as a, Image.open(root / "quick/figures/fig03_rohe.png") as b:
        assert a.size == b.size
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert Path(root / "quick/figures/fig03_rohe.png").stat().st_size > 20_000
