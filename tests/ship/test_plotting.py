"""Tests of torchplan.plotting on small synthetic data (Agg backend)."""
import math
import re
import subprocess
import sys

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from torchplan.ship import plotting  # noqa: E402
from torchplan.ship.plotting import SHIP_BEAM, SHIP_LENGTH, ship_outline  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def straight_run(T=1500.0, K=751, heading=0.0, speed=2.0):
    """A ship on a straight line at constant heading: x (K, 6)."""
    t = np.linspace(0.0, T, K)
    x = np.zeros((K, 6))
    x[:, 0] = speed * t * math.cos(heading)
    x[:, 1] = speed * t * math.sin(heading)
    x[:, 2] = heading
    x[:, 3] = speed
    return t, x


# ----------------------------------------------------------------------------- outline
def test_ship_outline_is_to_scale_and_points_along_heading():
    # heading 0 (north): bow tip L/2 north of the centre, stern corners L/2 south, beam across east
    P = ship_outline(100.0, 50.0, 0.0)
    assert P.shape == (5, 2)
    east, north = P[:, 0], P[:, 1]
    tip = P[np.argmax(north)]
    np.testing.assert_allclose(tip, [50.0, 100.0 + SHIP_LENGTH / 2], atol=1e-9)
    assert north.max() - north.min() == pytest.approx(SHIP_LENGTH, abs=1e-9)
    assert east.max() - east.min() == pytest.approx(SHIP_BEAM, abs=1e-9)
    # heading pi/2 (east): the tip is L/2 east of the centre, the hull lies along the east axis
    Q = ship_outline(0.0, 0.0, math.pi / 2)
    tipq = Q[np.argmax(Q[:, 0])]
    np.testing.assert_allclose(tipq, [SHIP_LENGTH / 2, 0.0], atol=1e-9)
    assert Q[:, 1].max() - Q[:, 1].min() == pytest.approx(SHIP_BEAM, abs=1e-9)
    # heading -2pi/3 (the paper's target): tip along (sin phi, cos phi) in (east, north)
    phi = -2 * math.pi / 3
    R = ship_outline(10.0, 20.0, phi)
    centre = np.array([20.0, 10.0])
    d = R - centre
    along = d @ np.array([math.sin(phi), math.cos(phi)])
    assert along.max() == pytest.approx(SHIP_LENGTH / 2, abs=1e-9)
    assert along.min() == pytest.approx(-SHIP_LENGTH / 2, abs=1e-9)


# ----------------------------------------------------------------------------- route
def test_route_draws_outline_every_150s_start_target_equal_aspect():
    t, x = straight_run(heading=math.pi / 4)
    target = (2000.0, 3500.0, -2 * math.pi / 3)
    fig = plotting.plot_route(t, x, label="demo", target=target)
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    polys = [p for p in ax.patches if isinstance(p, Polygon)]
    # 0, 150, ..., 1500 s: 11 outlines, plus the dashed target outline
    assert len(polys) == 11 + 1
    # the outline at t = 750 s is centred on the route point at 750 s
    k = int(np.argmin(abs(t - 750.0)))
    expected = ship_outline(x[k, 0], x[k, 1], x[k, 2])
    assert any(np.allclose(p.get_xy()[:5], expected, atol=1e-6) for p in polys)
    # route line: x data = east, y data = north
    route = [ln for ln in ax.get_lines() if ln.get_label() == "demo"][0]
    np.testing.assert_allclose(route.get_xdata(), x[:, 1])
    np.testing.assert_allclose(route.get_ydata(), x[:, 0])
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert "start" in labels and "target" in labels
    tgt = [ln for ln in ax.get_lines() if ln.get_label() == "target"][0]
    assert (tgt.get_xdata()[0], tgt.get_ydata()[0]) == (3500.0, 2000.0)
    assert ax.get_aspect() == 1.0
    assert "east" in ax.get_xlabel() and "north" in ax.get_ylabel()


def test_route_ax_reuse_overlays_on_the_same_figure():
    t, x = straight_run(heading=0.3)
    fig = plotting.plot_route(t, x, label="single-task", target=(1, 2, 0))
    ax = fig.axes[0]
    fig2 = plotting.plot_route(t, x * 0.5, label="task-priority", ax=ax, target=(1, 2, 0))
    assert fig2 is fig and len(fig.axes) == 1
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert "single-task" in labels and "task-priority" in labels
    assert labels.count("start") == 1 and labels.count("target") == 1  # legend entries once


def test_route_rejects_mismatched_shapes():
    t, x = straight_run()
    with pytest.raises(ValueError, match="x: expected shape"):
        plotting.plot_route(t[:-1], x)


def test_route_accepts_tensors():
    torch = pytest.importorskip("torch")
    t, x = straight_run(K=101)
    fig = plotting.plot_route(torch.tensor(t), torch.tensor(x))
    assert len(fig.axes[0].patches) == 11


# ----------------------------------------------------------------------------- states
def test_states_three_axes_with_the_data():
    t, x = straight_run(heading=0.5, K=51)
    fig = plotting.plot_states(t, x, label="a", target=(1.0, 2.0, 3.0))
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    for j, ax in enumerate(fig.axes):
        data = [ln for ln in ax.get_lines() if ln.get_label() == "a"][0]
        np.testing.assert_allclose(data.get_ydata(), x[:, j])
        np.testing.assert_allclose(data.get_xdata(), t)
    assert "phi" in fig.axes[2].get_ylabel() and "t" in fig.axes[2].get_xlabel()
    fig2 = plotting.plot_states(t, x + 1.0, label="b", ax=fig.axes)
    assert fig2 is fig
    assert all(sum(ln.get_label() in ("a", "b") for ln in ax.get_lines()) == 2 for ax in fig.axes)
    with pytest.raises(ValueError, match="ax: expected 3 Axes"):
        plotting.plot_states(t, x, ax=fig.axes[:2])


# ----------------------------------------------------------------------------- rudder
def test_rudder_with_bounds_drawn_once():
    t = np.linspace(0.0, 1500.0, 301)
    d = 0.3 * np.sin(2 * math.pi * t / 1500.0)
    fig = plotting.plot_rudder(t, d, label="single-task", bound=0.175)
    ax = fig.axes[0]
    fig2 = plotting.plot_rudder(t, 0.5 * d, label="task-priority", ax=ax, bound=0.175)
    assert fig2 is fig
    bounds = [ln for ln in ax.get_lines() if ln.get_gid() == "torchplan-rudder-bound"]
    assert sorted(float(ln.get_ydata()[0]) for ln in bounds) == [-0.175, 0.175]
    curves = [ln for ln in ax.get_lines() if ln.get_label() in ("single-task", "task-priority")]
    assert len(curves) == 2
    np.testing.assert_allclose(curves[0].get_ydata(), d)
    with pytest.raises(ValueError, match="delta"):
        plotting.plot_rudder(t, d[:-1])


# ----------------------------------------------------------------------------- convergence
def test_convergence_log_scale_and_stopped_samples():
    err = [3600.0 * 0.92 ** k for k in range(50)] + [None] * 10  # stopped after 50 iterations
    energy = list(np.linspace(5.0, 2.0, 60))
    fig = plotting.plot_convergence(err, energy, label="task-priority", tol=1e-6)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    a1, a2 = fig.axes
    assert a1.get_yscale() == "log" and a2.get_yscale() == "log"
    line = [ln for ln in a1.get_lines() if ln.get_label() == "task-priority"][0]
    y = np.asarray(line.get_ydata(), dtype=float)
    assert y.shape == (60,) and np.isnan(y[50:]).all()
    assert y[0] == pytest.approx(3600.0)
    fig2 = plotting.plot_convergence(np.array(err[:50], dtype=float), None, label="single-task", ax=fig.axes, tol=1e-6)
    assert fig2 is fig
    assert sum(ln.get_gid() == "torchplan-tol" for ln in a1.get_lines()) == 1
    assert "iteration" in a2.get_xlabel()


# ----------------------------------------------------------------------------- legends, styles, units
def legend_texts(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def curves(ax, labels):
    return [ln for ln in ax.get_lines() if ln.get_label() in labels]


def test_route_legend_says_the_time_between_hull_outlines():
    t, x = straight_run(heading=0.4)
    fig = plotting.plot_route(t, x, label="single-task", target=(1, 2, 0))
    assert "hull outline every 150 s (to scale)" in legend_texts(fig.axes[0])
    fig = plotting.plot_route(t, x, label="a", outline_every=100.0)
    texts = legend_texts(fig.axes[0])
    assert "hull outline every 100 s (to scale)" in texts
    # overlay: one legend entry for the outlines, two route styles
    fig = plotting.plot_route(t, x * 0.5, label="b", outline_every=100.0, ax=fig.axes[0])
    texts = legend_texts(fig.axes[0])
    assert sum("hull outline" in s for s in texts) == 1 and {"a", "b"} <= set(texts)
    a, b = curves(fig.axes[0], ("a", "b"))
    assert a.get_linestyle() != b.get_linestyle()


def test_state_targets_are_legend_entries_on_every_axis():
    t, x = straight_run(K=51)
    fig = plotting.plot_states(t, x, label="single-task", target=(2000.0, 3500.0, -2 * math.pi / 3))
    expected = ["target n_d = 2000 m", "target e_d = 3500 m", "target phi_d = -2.094 rad"]
    for ax, name in zip(fig.axes, expected):
        texts = legend_texts(ax)
        assert name in texts and "single-task" in texts
        (line,) = [ln for ln in ax.get_lines() if ln.get_label() == name]
        assert line.get_linestyle() == ":"
    # a second overlay with the same target adds no second target entry, and a different line style
    fig = plotting.plot_states(t, x + 1.0, label="task-priority", target=(2000.0, 3500.0, -2 * math.pi / 3), ax=fig.axes)
    for ax, name in zip(fig.axes, expected):
        assert legend_texts(ax).count(name) == 1
        a, b = curves(ax, ("single-task", "task-priority"))
        assert a.get_linestyle() != b.get_linestyle()


def test_rudder_overlay_curves_differ_in_line_style_from_each_other_and_the_bounds():
    t = np.linspace(0.0, 1500.0, 301)
    fig = plotting.plot_rudder(t, 0.3 * np.sin(t / 200.0), label="single-task")
    plotting.plot_rudder(t, 0.1 * np.sin(t / 200.0), label="task-priority", ax=fig.axes[0])
    ax = fig.axes[0]
    a, b = curves(ax, ("single-task", "task-priority"))
    bound = [ln for ln in ax.get_lines() if ln.get_gid() == "torchplan-rudder-bound"][0]
    assert len({a.get_linestyle(), b.get_linestyle(), bound.get_linestyle()}) == 3
    assert "bound +-0.175 rad" in legend_texts(ax)


def test_convergence_axes_have_units_and_curves_differ_without_colour():
    err = [3600.0 * 0.9 ** k for k in range(80)]
    en = list(np.linspace(5.0, 2.0, 80))
    fig = plotting.plot_convergence(err, en, label="single-task", color="tab:blue", tol=1e-6)
    plotting.plot_convergence(err[:60], en[:60], label="task-priority", color="tab:blue", tol=1e-6, ax=fig.axes)
    a1, a2 = fig.axes
    assert a1.get_ylabel() == "||e1|| [m]" and a2.get_ylabel().endswith("[rad$^2$ s]")
    assert a2.get_xlabel() == "iteration [-]"  # the shared x-axis is labelled once, at the bottom
    for ax in (a1, a2):
        s, p = curves(ax, ("single-task", "task-priority"))
        # same colour on purpose: style and marker alone must tell them apart
        assert s.get_linestyle() != p.get_linestyle() and s.get_marker() != p.get_marker()
        assert s.get_marker() not in ("", "None", None)
        assert {"single-task", "task-priority"} <= set(legend_texts(ax))
    # a curve keeps its style across the two axes
    assert curves(a1, ("single-task",))[0].get_linestyle() == curves(a2, ("single-task",))[0].get_linestyle()
    assert "tol 1e-06 m" in legend_texts(a1)


def test_every_axis_has_a_unit():
    t, x = straight_run(K=51)
    figs = [plotting.plot_route(t, x, target=(1, 2, 0)), plotting.plot_states(t, x, target=(1, 2, 0)),
            plotting.plot_rudder(t, x[:, 2]), plotting.plot_convergence([1.0, 0.1], [2.0, 1.0])]
    for fig in figs:
        # stacked axes share the x-axis: it is labelled on the bottom one
        for text in [ax.get_ylabel() for ax in fig.axes] + [fig.axes[-1].get_xlabel()]:
            assert re.search(r"\[[^\]]+\]", text), (fig, text)


def test_results_markdown_gives_units():
    from torchplan.ship.paper import results_markdown

    cfg = dict(variant="paper", T=1500.0, omega=0.0042, dt=2.0, tol=1e-6, max_iter=1000, extra_iterations=0,
               jacobian="variational", gains=[[0.08, 0.0], [0.08, 0.04]], rudder_bound=0.175)
    row = dict(algorithm="single", status="converged", iterations=269, error_norm=8.1e-7, lam=[3e5, 0, 0.1, 0, 0],
               thrust=3e5, max_abs_rudder=0.67, energy=2.19, fraction_outside_bound=0.25, wall_time=20.0)
    md = results_markdown(cfg, [row, dict(row, algorithm="priority")])
    header = [ln for ln in md.splitlines() if ln.startswith("| algorithm")][0]
    for unit in ("‖e1‖ [m]", "thrust [kN]", "max abs δ [rad]", "½λᵀQλ [rad² s]", "[% of T]", "wall time [s]"):
        assert unit in header, unit
    assert "| 8.100e-07 |" in md and "½∫₀ᵀ δ(t)² dt [rad² s]" in md


# ----------------------------------------------------------------------------- import hygiene
def test_importing_torchplan_does_not_import_pyplot():
    code = ("import sys, torch; d = torch.get_default_dtype(); import torchplan, torchplan.ship.plotting, torchplan.ship.paper, "
            "torchplan.cli; torchplan.cli.build_parser(); "
            "print('matplotlib.pyplot' in sys.modules, torch.get_default_dtype() == d)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"], out.stdout + out.stderr
