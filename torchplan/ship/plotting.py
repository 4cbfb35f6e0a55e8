"""Figures of the ship experiment (matplotlib; pyplot is imported inside the functions only).

Every function takes ``ax=None`` (a new figure is made when it is None) and
returns the :class:`matplotlib.figure.Figure` it drew on, so several
trajectories can be overlaid by passing the same ``ax`` again.  Inputs may be
numpy arrays or tensors; one trajectory per call:

* :func:`plot_route`: route in the North-East plane (east on the x-axis,
  north on the y-axis, equal aspect) with a to-scale ship outline every
  ``outline_every`` seconds, start and target marked;
* :func:`plot_states`: ``n(t)``, ``e(t)``, ``phi(t)`` (three stacked axes);
* :func:`plot_rudder`: ``delta(t)`` with the ``+-bound`` lines;
* :func:`plot_convergence`: ``||e_1||`` and rudder energy against iteration
  (two stacked axes, log scale).

Trajectories come from :func:`torchplan.rollout` (``Trajectory.x (B, K, n)``,
pass one sample ``x[b]``) and controls from ``basis.controls(lam, t)``.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["ship_outline", "plot_route", "plot_states", "plot_rudder", "plot_convergence",
           "SHIP_LENGTH", "SHIP_BEAM"]

SHIP_LENGTH = 175.0  #: container ship length L [m] (Table I)
SHIP_BEAM = 25.4  #: beam [m] (Son & Nomoto container ship)
_BOUND_GID = "torchplan-rudder-bound"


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
               target=None, length: float = SHIP_LENGTH, beam: float = SHIP_BEAM, title: str | None = None):
    """Route ``(e(t), n(t))`` with the ship's outline every ``outline_every`` s.

    times ``(K,)``; x ``(K, n)`` with columns ``(n, e, phi, ...)``; target
    ``(n_d, e_d, phi_d)`` or None.  Returns the figure.
    """
    from matplotlib.patches import Polygon

    t, x = _np(times), _np(x)
    if x.ndim != 2 or x.shape[0] != t.shape[0] or x.shape[1] < 3:
        raise ValueError(f"x: expected shape ({t.shape[0]}, >=3) matching times, got {x.shape}")
    fig, (ax,) = _new_axes(ax, 1, figsize=(7.0, 5.0))
    (line,) = ax.plot(x[:, 1], x[:, 0], color=color, label=label, lw=1.0)
    color = line.get_color()
    if outline_every and outline_every > 0:
        marks = np.arange(t[0], t[-1] + 1e-9 * max(1.0, abs(t[-1])), outline_every)
        for tk in marks:
            nk, ek, pk = (np.interp(tk, t, x[:, j]) for j in range(3))
            ax.add_patch(Polygon(ship_outline(nk, ek, pk, length=length, beam=beam), closed=True,
                                 facecolor=color, edgecolor="k", alpha=0.8, lw=0.6, zorder=3))
    ax.plot(x[0, 1], x[0, 0], "o", color="k", ms=6, label="start" if not _has_label(ax, "start") else None)
    if target is not None:
        tg = _np(target)
        ax.plot(tg[1], tg[0], "*", color="tab:red", ms=12, label="target" if not _has_label(ax, "target") else None)
        ax.add_patch(Polygon(ship_outline(tg[0], tg[1], tg[2], length=length, beam=beam), closed=True,
                             fill=False, edgecolor="tab:red", ls="--", lw=1.0))
    ax.set_xlabel("east e [m]")
    ax.set_ylabel("north n [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return fig


def _has_label(ax, label: str) -> bool:
    return any(a.get_label() == label for a in ax.get_lines())


def plot_states(times, x, *, ax=None, label: str | None = None, color=None, target=None, title: str | None = None):
    """``n``, ``e`` [m] and ``phi`` [rad] against ``t`` on three stacked axes.

    ``ax``: None or a sequence of three Axes.  times ``(K,)``, x ``(K, >=3)``;
    target ``(n_d, e_d, phi_d)`` draws dotted lines.  Returns the figure.
    """
    t, x = _np(times), _np(x)
    if x.ndim != 2 or x.shape[0] != t.shape[0] or x.shape[1] < 3:
        raise ValueError(f"x: expected shape ({t.shape[0]}, >=3) matching times, got {x.shape}")
    fig, axes = _new_axes(ax, 3, figsize=(7.0, 5.0))
    names = ("n [m]", "e [m]", "phi [rad]")
    for j, a in enumerate(axes):
        a.plot(t, x[:, j], color=color, label=label, lw=1.5)
        if target is not None:
            a.axhline(float(_np(target)[j]), color="tab:red", ls=":", lw=1.0)
        a.set_ylabel(names[j])
        a.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if label is not None:
        axes[0].legend(loc="best", fontsize=8)
    if title:
        axes[0].set_title(title)
    return fig


def plot_rudder(times, delta, *, ax=None, bound: float | None = 0.175, label: str | None = None, color=None,
                title: str | None = None):
    """Rudder angle ``delta(t)`` [rad] with horizontal lines at ``+-bound``.

    times ``(K,)``, delta ``(K,)``.  The bound lines are drawn once per Axes.
    Returns the figure.
    """
    t, d = _np(times), _np(delta)
    if d.shape != t.shape:
        raise ValueError(f"delta: expected shape {t.shape} matching times, got {d.shape}")
    fig, (ax,) = _new_axes(ax, 1, figsize=(7.0, 5.0))
    ax.plot(t, d, color=color, label=label, lw=1.5)
    if bound is not None and not any(ln.get_gid() == _BOUND_GID for ln in ax.get_lines()):
        for sgn in (1.0, -1.0):
            ax.axhline(sgn * bound, color="k", ls="--", lw=1.0, gid=_BOUND_GID,
                       label=f"bound +-{bound:g} rad" if sgn > 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("rudder delta [rad]")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return fig


def plot_convergence(error_norm, energy=None, *, ax=None, label: str | None = None, color=None, tol: float | None = None,
                     title: str | None = None):
    """``||e_1||`` (top) and rudder energy (bottom) against iteration, log scale.

    error_norm, energy ``(I+1,)`` (NaN/None entries after a sample stopped
    are skipped).  ``ax``: None or a sequence of two Axes.  ``tol`` draws the
    tolerance line once.  Returns the figure.
    """
    err = _np([np.nan if v is None else v for v in error_norm] if isinstance(error_norm, list) else error_norm)
    fig, (a1, a2) = _new_axes(ax, 2, figsize=(7.0, 5.0))
    it = np.arange(err.shape[0])
    (line,) = a1.semilogy(it, err, color=color, label=label, lw=1.5)
    if tol is not None and not any(ln.get_gid() == "torchplan-tol" for ln in a1.get_lines()):
        a1.axhline(tol, color="k", ls="--", lw=1.0, gid="torchplan-tol", label=f"tol {tol:g}")
    a1.set_ylabel("||e1||")
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(loc="best", fontsize=8)
    if energy is not None:
        en = _np([np.nan if v is None else v for v in energy] if isinstance(energy, list) else energy)
        a2.semilogy(np.arange(en.shape[0]), en, color=line.get_color(), label=label, lw=1.5)
    a2.set_ylabel("rudder energy 1/2 lam^T Q lam")
    a2.set_xlabel("iteration")
    a2.grid(True, which="both", alpha=0.3)
    if title:
        a1.set_title(title)
    return fig
