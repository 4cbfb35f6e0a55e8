"""Tests of torchplan.plotting on small synthetic data (Agg backend)."""
import math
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


# ----------------------------------------------------------------------------- import hygiene
def test_importing_torchplan_does_not_import_pyplot():
    code = ("import sys, torch; d = torch.get_default_dtype(); import torchplan, torchplan.ship.plotting, torchplan.ship.paper, "
            "torchplan.cli; torchplan.cli.build_parser(); "
            "print('matplotlib.pyplot' in sys.modules, torch.get_default_dtype() == d)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"], out.stdout + out.stderr
