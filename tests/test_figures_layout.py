"""Figure layout and the printed table, as a new user saw them: labels that overlap, a fall's title and
note off the figure, a legend over the title, a 3-D plot of three runs on top of each other, a stand
phase reported as a steady gait."""
import io

import numpy as np
import pytest

import runtime
from runtime.analysis import cli, figures


@pytest.fixture(scope="module")
def fall(model, graphs):
    r = runtime.simulate(model=model, graphs=graphs, law="level1", model_error=0.03, seed=0)
    assert not r.success
    return r


@pytest.fixture(scope="module")
def nominal(model, graphs):
    return runtime.simulate(model=model, graphs=graphs)


@pytest.fixture
def drawn(monkeypatch):
    """Figures drawn but not saved: the list of Figure objects."""
    figs = []
    monkeypatch.setattr(figures, "_save", lambda fig, path, dpi=120: figs.append(fig) or path)
    return figs


def _boxes(fig):
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    return r, fig.bbox


def _inside(bb, outer, tol=1.0):
    return bb.x0 >= outer.x0 - tol and bb.x1 <= outer.x1 + tol and bb.y0 >= outer.y0 - tol and bb.y1 <= outer.y1 + tol


def test_a_falls_stick_diagram_keeps_title_note_and_legend_apart_and_inside(fall, drawn, tmp_path):
    cli.figures(fall, tmp_path, "fall", gif=False)
    fig = drawn[0]
    r, outer = _boxes(fig)
    ax = fig.axes[0]
    title = ax.title.get_window_extent(r)
    legend = ax.get_legend().get_window_extent(r)
    assert _inside(title, outer) and _inside(legend, outer)
    assert not title.overlaps(legend)
    notes = [t for t in ax.texts if "fell:" in t.get_text()]
    assert notes and all(_inside(t.get_window_extent(r), ax.bbox, tol=2.0) for t in notes)
    for f in drawn:   # every figure of the run: its texts inside the figure
        rr, out = _boxes(f)
        for t in f.texts + [a.title for a in f.axes]:
            if t.get_text():
                assert _inside(t.get_window_extent(rr), out), t.get_text()


def test_stick_diagram_phase_labels_do_not_overlap(nominal, drawn, tmp_path):
    figures.stick_diagram(nominal, tmp_path / "s.png")
    r, _ = _boxes(drawn[0])
    boxes = [t.get_window_extent(r) for t in drawn[0].axes[0].texts]
    assert len(boxes) >= 4
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not boxes[i].overlaps(boxes[j]), [t.get_text() for t in drawn[0].axes[0].texts]


def test_phase_curves_of_several_runs_are_side_by_side_with_a_key(nominal, fall, drawn, tmp_path):
    figures.phase_curve([nominal, fall], tmp_path / "p.png", labels=["nominal", "fall"])
    axes = drawn[0].axes
    assert len(axes) == 2
    for ax in axes:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert "just before an impact" in labels and "the impact's energy jump" in labels
    np.testing.assert_allclose(axes[0].get_xlim(), axes[1].get_xlim())   # one scale for comparison


def test_rest_phases_are_not_reported_as_a_gait(nominal):
    stand = [p for p in nominal.phases if p.graph == "stand"]
    assert stand and all(p.steady_speed is None and p.steady_stride is None and p.energy_per_m is None
                         for p in stand)
    out = io.StringIO()
    cli.table(nominal, output=out)
    last = out.getvalue().splitlines()[5].split()
    assert last[1] == "stand" and last[5] == "-" and last[6] == "-" and last[9] == "-"
