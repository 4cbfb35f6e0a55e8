"""Figures of the ship experiment (matplotlib; pyplot is imported inside the functions only).

Every function takes ``ax=None`` (a new figure is made when it is None) and
returns the :class:`matplotlib.figure.Figure` it drew on, so several
trajectories can be overlaid by passing the same ``ax`` again.  Inputs may be
numpy arrays or tensors; one trajectory per call:

* :func:`plot_route`: route in the North-East plane (east on the x-axis,
  north on the y-axis, equal aspect) with a to-scale ship outline every
  ``outline_every`` seconds (the legend says how many), start and target marked;
* :func:`plot_states`: ``n(t)``, ``e(t)``, ``phi(t)`` (three stacked axes),
  the target values as legend entries;
* :func:`plot_rudder`: ``delta(t)`` with the ``+-bound`` lines;
* :func:`plot_convergence`: ``||e_1||`` [m] and rudder energy [rad^2 s]
  against iteration (two stacked axes, log scale).

Curves overlaid on one Axes get different line styles (solid, dashed,
dash-dot, dotted; the convergence curves also markers), so they stay
distinguishable without colour.  Every axis label carries a unit.
:func:`write_result_figures` draws the route, state and rudder figures (and
the convergence figure when the result has a history) of a saved or fresh
:class:`~torchplan.result.PlanResult` of the container ship.

Trajectories come from :func:`torchplan.rollout` (``Trajectory.x (B, K, n)``,
pass one sample ``x[b]``) or :meth:`PlanResult.trajectory
<torchplan.result.PlanResult.trajectory>`, controls from ``basis.controls(lam, t)``.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["ship_outline", "plot_route", "plot_states", "plot_rudder", "plot_convergence", "write_result_figures",
           "SHIP_LENGTH", "SHIP_BEAM", "LINESTYLES", "MARKERS", "ERROR_LABEL", "ENERGY_LABEL", "ITERATION_LABEL"]

SHIP_LENGTH = 175.0  #: container ship length L [m] (Table I)
SHIP_BEAM = 25.4  #: beam [m] (Son & Nomoto container ship)
#: line styles (and markers, convergence plot) of the 1st, 2nd, ... curve on one Axes
LINESTYLES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "D", "v")
#: axis labels of the convergence plot; ||e1|| mixes metres (n, e) and radians (phi), dominated by metres
ERROR_LABEL = "||e1|| [m]"
ENERGY_LABEL = r"rudder energy $\frac{1}{2}\int\delta^2 dt$ [rad$^2$ s]"
ITERATION_LABEL = "iteration [-]"
_BOUND_GID = "torchplan-rudder-bound"
_CURVE_GID = "torchplan-curve"
_OUTLINE_GID = "torchplan-hull"


def _curve_style(ax, linestyle=None):
    """``(linestyle, index)`` of the next curve on ``ax``: the index counts the curves drawn there before."""
    k = sum(ln.get_gid() == _CURVE_GID for ln in ax.get_lines())
    return (LINESTYLES[k % len(LINESTYLES)] if linestyle is None else linestyle), k


def _np(a) -> np.ndarray:
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=float)


def _new_axes(ax, count: int, *, figsize, sharex: bool = True):
    """``ax`` as a list of ``count`` Axes, creating a figure when it is None."""
    if ax is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(count, 1, figsize=figsize, sharex=sharex, squeeze=False)
        return fig, list(axes[:, 0])
    axes = [ax] if count == 1 and not isinstance(ax, (list, tuple, np.ndarray)) else list(np.ravel(ax))
    if len(axes) != count:
        raise ValueError(f"ax: expected {count} Axes, got {len(axes)}; pass ax=None to create them")
    return axes[0].figure, axes


def _finish(fig, ax, xlabel: str, ylabel: str, title: str | None):
    """Axis labels, a light grid, the title (if any) and a legend on a single-axes figure; returns ``fig``."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return fig


def ship_outline(n: float, e: float, phi: float, *, length: float = SHIP_LENGTH, beam: float = SHIP_BEAM,
                 bow: float = 0.2) -> np.ndarray:
    """Corners ``(5, 2)`` of a pointed-bow hull as ``(east, north)`` points.

    The hull is a rectangle ``length x beam`` centred at ``(n, e)`` whose
    forward ``bow * length`` tapers to a point; it points along the heading
    ``phi`` (0: north, pi/2: east, NED convention).
    """
    half_l, half_b = 0.5 * length, 0.5 * beam
    shoulder = half_l - bow * length
    body = np.array([[-half_l, -half_b], [shoulder, -half_b], [half_l, 0.0], [shoulder, half_b], [-half_l, half_b]])
    c, s = math.cos(phi), math.sin(phi)
    north = n + body[:, 0] * c - body[:, 1] * s
    east = e + body[:, 0] * s + body[:, 1] * c
    return np.stack([east, north], axis=1)


def plot_route(times, x, *, ax=None, label: str | None = None, color=None, outline_every: float = 150.0,
               target=None, length: float = SHIP_LENGTH, beam: float = SHIP_BEAM, title: str | None = None,
               linestyle: str | None = None):
    """Route ``(e(t), n(t))`` with the ship's outline every ``outline_every`` s.

    times ``(K,)``; x ``(K, n)`` with columns ``(n, e, phi, ...)``; target
    ``(n_d, e_d, phi_d)`` or None.  The legend names the outline interval
    (``"hull outline every 150 s"``, once per Axes).  linestyle: default the
    next of :data:`LINESTYLES` on ``ax``.  Returns the figure.
    """
    from matplotlib.patches import Polygon

    t, x = _np(times), _np(x)
    if x.ndim != 2 or x.shape[0] != t.shape[0] or x.shape[1] < 3:
        raise ValueError(f"x: expected shape ({t.shape[0]}, >=3) matching times, got {x.shape}")
    fig, (ax,) = _new_axes(ax, 1, figsize=(7.0, 5.0))
    ls, _ = _curve_style(ax, linestyle)
    (line,) = ax.plot(x[:, 1], x[:, 0], color=color, label=label, lw=1.0, ls=ls, gid=_CURVE_GID)
    color = line.get_color()
    if outline_every and outline_every > 0:
        marks = np.arange(t[0], t[-1] + 1e-9 * max(1.0, abs(t[-1])), outline_every)
        named = any(p.get_gid() == _OUTLINE_GID and p.get_label() and not p.get_label().startswith("_")
                    for p in ax.patches)
        for i, tk in enumerate(marks):
            nk, ek, pk = (np.interp(tk, t, x[:, j]) for j in range(3))
            name = f"hull outline every {outline_every:g} s (to scale)" if i == 0 and not named else None
            ax.add_patch(Polygon(ship_outline(nk, ek, pk, length=length, beam=beam), closed=True, label=name,
                                 facecolor=color, edgecolor="k", alpha=0.8, lw=0.6, zorder=3, gid=_OUTLINE_GID))
    ax.plot(x[0, 1], x[0, 0], "o", color="k", ms=6, label="start" if not _has_label(ax, "start") else None)
    if target is not None:
        tg = _np(target)
        ax.plot(tg[1], tg[0], "*", color="tab:red", ms=12, label="target" if not _has_label(ax, "target") else None)
        ax.add_patch(Polygon(ship_outline(tg[0], tg[1], tg[2], length=length, beam=beam), closed=True,
                             fill=False, edgecolor="tab:red", ls="--", lw=1.0))
    ax.set_aspect("equal", adjustable="datalim")
    return _finish(fig, ax, "east e [m]", "north n [m]", title)


def _has_label(ax, label: str) -> bool:
    return any(a.get_label() == label for a in ax.get_lines())


def plot_states(times, x, *, ax=None, label: str | None = None, color=None, target=None, title: str | None = None,
                linestyle: str | None = None):
    """``n``, ``e`` [m] and ``phi`` [rad] against ``t`` on three stacked axes.

    ``ax``: None or a sequence of three Axes.  times ``(K,)``, x ``(K, >=3)``;
    target ``(n_d, e_d, phi_d)`` draws dotted red lines, named in each Axes'
    legend (``"target n_d = 2000 m"``; once per value).  Returns the figure.
    """
    t, x = _np(times), _np(x)
    if x.ndim != 2 or x.shape[0] != t.shape[0] or x.shape[1] < 3:
        raise ValueError(f"x: expected shape ({t.shape[0]}, >=3) matching times, got {x.shape}")
    fig, axes = _new_axes(ax, 3, figsize=(7.0, 5.0))
    names = ("n [m]", "e [m]", "phi [rad]")
    symbols, units = ("n_d", "e_d", "phi_d"), ("m", "m", "rad")
    for j, a in enumerate(axes):
        ls, _ = _curve_style(a, linestyle)
        a.plot(t, x[:, j], color=color, label=label, lw=1.5, ls=ls, gid=_CURVE_GID)
        if target is not None:
            value = float(_np(target)[j])
            name = f"target {symbols[j]} = {value:.4g} {units[j]}"
            if not _has_label(a, name):
                a.axhline(value, color="tab:red", ls=":", lw=1.0, label=name)
        a.set_ylabel(names[j])
        a.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if label is not None or target is not None:
        for a in axes:
            a.legend(loc="best", fontsize=7)
    if title:
        axes[0].set_title(title)
    return fig


def plot_rudder(times, delta, *, ax=None, bound: float | None = 0.175, label: str | None = None, color=None,
                title: str | None = None, linestyle: str | None = None):
    """Rudder angle ``delta(t)`` [rad] with horizontal lines at ``+-bound``.

    times ``(K,)``, delta ``(K,)``.  The bound lines (black, dotted) are
    drawn once per Axes.  Returns the figure.
    """
    t, d = _np(times), _np(delta)
    if d.shape != t.shape:
        raise ValueError(f"delta: expected shape {t.shape} matching times, got {d.shape}")
    fig, (ax,) = _new_axes(ax, 1, figsize=(7.0, 5.0))
    ls, _ = _curve_style(ax, linestyle)
    ax.plot(t, d, color=color, label=label, lw=1.5, ls=ls, gid=_CURVE_GID)
    if bound is not None and not any(ln.get_gid() == _BOUND_GID for ln in ax.get_lines()):
        for sgn in (1.0, -1.0):
            ax.axhline(sgn * bound, color="k", ls=":", lw=1.0, gid=_BOUND_GID,
                       label=f"bound +-{bound:g} rad" if sgn > 0 else None)
    return _finish(fig, ax, "t [s]", "rudder delta [rad]", title)


def plot_convergence(error_norm, energy=None, *, ax=None, label: str | None = None, color=None, tol: float | None = None,
                     title: str | None = None, linestyle: str | None = None, marker: str | None = None):
    """``||e_1||`` [m] (top) and rudder energy [rad^2 s] (bottom) against iteration, log scale.

    error_norm, energy ``(I+1,)`` (NaN/None entries after a sample stopped
    are skipped).  ``ax``: None or a sequence of two Axes.  ``tol`` draws the
    tolerance line once.  Each call's curves get the next line style of
    :data:`LINESTYLES` and marker of :data:`MARKERS` (about 12 markers per
    curve), the same on both Axes.  ``||e_1||`` is the norm of
    ``(n - n_d, e - e_d, phi - phi_d)``: metres, with the heading error in
    radians counted as metres.  Returns the figure.
    """
    err = _np([np.nan if v is None else v for v in error_norm] if isinstance(error_norm, list) else error_norm)
    fig, (a1, a2) = _new_axes(ax, 2, figsize=(7.0, 5.0))
    ls, k = _curve_style(a1, linestyle)
    mk = MARKERS[k % len(MARKERS)] if marker is None else marker
    style = dict(color=color, label=label, lw=1.5, ls=ls, marker=mk, ms=4, gid=_CURVE_GID)
    it = np.arange(err.shape[0])

    def every(y):  # ~12 markers, shifted per curve so that coinciding curves show both marker kinds
        step = max(1, int(np.isfinite(y).sum()) // 12)
        return (k * step // 3 % step, step)

    (line,) = a1.semilogy(it, err, markevery=every(err), **style)
    if tol is not None and not any(ln.get_gid() == "torchplan-tol" for ln in a1.get_lines()):
        a1.axhline(tol, color="k", ls=":", lw=1.0, gid="torchplan-tol", label=f"tol {tol:g} m")
    a1.set_ylabel(ERROR_LABEL)
    a1.grid(True, which="both", alpha=0.3)
    if label is not None or tol is not None:
        a1.legend(loc="best", fontsize=8)
    if energy is not None:
        en = _np([np.nan if v is None else v for v in energy] if isinstance(energy, list) else energy)
        style["color"] = line.get_color()
        a2.semilogy(np.arange(en.shape[0]), en, markevery=every(en), **style)
        if label is not None:
            a2.legend(loc="best", fontsize=8)
    a2.set_ylabel(ENERGY_LABEL)
    a2.set_xlabel(ITERATION_LABEL)
    a2.grid(True, which="both", alpha=0.3)
    if title:
        a1.set_title(title)
    return fig


def write_result_figures(result, out, *, samples=None, labels=None, bound: float | None = 0.175,
                         prefix: str = "", title: str | None = None, max_samples: int = 8) -> list[str]:
    """The route, state and rudder figures of a ship :class:`~torchplan.result.PlanResult` as PNGs in ``out``.

    Writes ``route.png``, ``states.png``, ``rudder.png`` (``delta = u[:, 1]``)
    and, when the result has a history, ``convergence.png`` (``||e1||`` and
    the ``"energy"`` task if there is one), each ``prefix``-ed, all samples of
    ``samples`` (default: the first ``max_samples``) overlaid.  The states
    come from :meth:`PlanResult.trajectory <torchplan.result.PlanResult.trajectory>`
    on the integrator's grid; the target from ``result.info["target"]``.
    labels: one legend label per sample (default ``"#b status"``).  Returns
    the paths written.  ``ValueError`` for a result whose system is not a
    container ship (outputs other than ``(n, e, phi)``).
    """
    import os

    import matplotlib.pyplot as plt
    import torch

    from ..atomic import atomic_savefig

    system = result.info.get("system")
    if system is not None and tuple(getattr(system, "output_names", ())) != ("n", "e", "phi"):
        raise ValueError(f"result: the figures are those of the container ship (outputs n, e, phi); this result's "
                         f"system is {type(system).__name__}; plot its trajectory() yourself")
    B = len(result)
    samples = list(range(min(B, max_samples))) if samples is None else [int(b) for b in samples]
    bad = [b for b in samples if not 0 <= b < B]
    if bad or not samples:
        raise ValueError(f"samples: expected indices in 0..{B - 1}, got {bad or samples}")
    status = result.status_labels()
    labels = [f"#{b} {status[b]}" for b in samples] if labels is None else list(labels)
    if len(labels) != len(samples):
        raise ValueError(f"labels: expected {len(samples)} labels (one per sample), got {len(labels)}")
    tr = result.trajectory()
    T = float(result.info["T"])
    t_u = torch.linspace(0.0, T, 3001, dtype=result.lam.dtype, device=result.lam.device)
    u = result.controls(t_u)
    target = result.info.get("target")
    if target is not None:
        target = torch.as_tensor(target, dtype=result.lam.dtype)
        target = target.expand(B, -1) if target.dim() == 1 else target
    colors = plt.rcParams["axes.prop_cycle"].by_key().get("color", [None])
    paths = []

    def save(fig, name):
        fig.set_size_inches(7.0, 5.0)
        fig.tight_layout()
        path = os.path.join(out, prefix + name)
        atomic_savefig(fig, path, dpi=100)
        plt.close(fig)
        paths.append(path)

    sub = f"\n{title}" if title else ""
    figs = dict(route=None, states=None, rudder=None)
    for i, (b, lab) in enumerate(zip(samples, labels)):
        c = colors[i % len(colors)]
        tg = None if target is None else target[b]
        f = figs["route"]
        figs["route"] = plot_route(tr.times, tr.x[b], label=lab, color=c, target=tg,
                                   ax=None if f is None else f.axes[0], title="Route" + sub)
        f = figs["states"]
        figs["states"] = plot_states(tr.times, tr.x[b], label=lab, color=c, target=tg,
                                     ax=None if f is None else f.axes, title="Position and heading" + sub)
        f = figs["rudder"]
        figs["rudder"] = plot_rudder(t_u, u[b, :, 1], label=lab, color=c, bound=bound,
                                     ax=None if f is None else f.axes[0], title="Rudder angle" + sub)
    for name, fig in figs.items():
        save(fig, f"{name}.png")
    if result.history is not None:
        fig = None
        names = list(result.task_names)
        energy = result.history.task_values[names.index("energy")][..., 0] if "energy" in names else None
        settings = result.info.get("settings")
        tol = settings.get("tol") if isinstance(settings, dict) else getattr(settings, "tol", None)
        for i, (b, lab) in enumerate(zip(samples, labels)):
            fig = plot_convergence(result.history.error_norm[:, b], None if energy is None else energy[:, b],
                                   label=lab, color=colors[i % len(colors)], tol=tol,
                                   ax=None if fig is None else fig.axes, title="Convergence" + sub)
        save(fig, "convergence.png")
    return paths
