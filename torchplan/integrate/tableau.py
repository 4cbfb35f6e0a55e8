"""Butcher tableaus of the explicit Runge-Kutta methods the fixed-step backends share.

A step of an explicit Runge-Kutta method with ``s`` stages on ``[t0, t0 + h]``:

    k_i = F(t0 + c_i h, y0 + h sum_{j<i} a_ij k_j),   i = 1 .. s
    y1  = y0 + h sum_i b_i k_i

Integrating the variational equations ``xi' = A xi + G Psi`` on the same stages
(``Psi`` tabled at the stage times ``t0 + c_i h``) gives the exact derivative of the
discrete end-point map, whatever the tableau.

* ``"rk4"``: torchdiffeq's 3/8-rule RK4 (order 4, 4 stages).  Its backends keep
  torchdiffeq's operation order (:func:`~torchplan.integrate.rhs.rk38_step`), so this
  table only documents it and serves the generic code paths' tests.
* ``"dop853"``: the 8th-order solution of Hairer's DOP853 (Dormand-Prince 8(5,3);
  Hairer, Norsett, Wanner, *Solving ODEs I*, 2nd ed., section II.10), 12 stages, used
  as a fixed-step method: no error estimate, no step control (the planner chooses the
  step, :mod:`torchplan.planner.discretisation`).  The coefficients are the published
  ones to double precision; ``tests/integrate/test_tableau.py`` checks the order
  conditions up to order 8 and a closed-form rollout.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tableau", "TABLEAUS", "tableau", "RK4_38", "DOP853"]


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge-Kutta method: ``c (s,)``, ``a`` (rows ``a[i]`` of length ``i``), ``b (s,)``."""

    name: str
    order: int
    c: tuple
    a: tuple
    b: tuple

    @property
    def stages(self) -> int:
        return len(self.b)

    def __post_init__(self):
        s = len(self.b)
        if len(self.c) != s or len(self.a) != s or any(len(row) != i for i, row in enumerate(self.a)):
            raise ValueError(f"tableau {self.name!r}: expected c (s,), b (s,) and rows a[i] of length i")


RK4_38 = Tableau(
    name="rk4", order=4,
    c=(0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0),
    a=((), (1.0 / 3.0,), (-1.0 / 3.0, 1.0), (1.0, -1.0, 1.0)),
    b=(0.125, 0.375, 0.375, 0.125),
)

DOP853 = Tableau(
    name="dop853", order=8,
    c=(0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726,
       0.3333333333333333, 0.25, 0.3076923076923077, 0.6512820512820513, 0.6, 0.8571428571428571, 1.0),
    a=(
        (),
        (0.05260015195876773,),
        (0.0197250569845379, 0.0591751709536137),
        (0.02958758547680685, 0.0, 0.08876275643042054),
        (0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792),
        (0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242),
        (0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125),
        (0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328, -0.015319437748624402,
         0.008273789163814023),
        (0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726, 27.59209969944671,
         20.154067550477894, -43.48988418106996),
        (0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843, 21.230051448181193,
         15.279233632882423, -33.28821096898486, -0.020331201708508627),
        (-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295, -8.149787010746927,
         -18.52006565999696, 22.739487099350505, 2.4936055526796523, -3.0467644718982196),
        (2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625, -17.9589318631188,
         27.94888452941996, -2.8589982771350235, -8.87285693353063, 12.360567175794303, 0.6433927460157636),
    ),
    b=(0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585,
       0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259),
)

#: method name -> tableau (the names of :class:`~torchplan.integrate.Integrator`'s ``method``)
TABLEAUS = {t.name: t for t in (RK4_38, DOP853)}


def tableau(method: str) -> Tableau:
    """The tableau of a fixed-step ``method`` (``"rk4"``, ``"dop853"``)."""
    try:
        return TABLEAUS[method]
    except KeyError:
        raise ValueError(f"method: no Butcher tableau for {method!r}; expected one of {tuple(TABLEAUS)}") from None
