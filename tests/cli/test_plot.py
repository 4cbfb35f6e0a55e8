"""CLI `torchplan plot` and `torchplan solve --plot`: files, figure contents, one-line errors."""
import json
import math

import numpy as np
import pytest
import torch

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torchplan as tp  # noqa: E402
from torchplan.cli import main  # noqa: E402
from torchplan.result import PlanResult  # noqa: E402

# a short ship problem (as in test_cli.py): T = 300 s, RK4 at 5 s; eager, so nothing compiles
QUICK = ["--T", "300", "--dt", "5", "--target", "991.5", "20", "0.02", "--discretisation-tol", "1e-2", "--no-compile"]
FIGURES = ["route.png", "states.png", "rudder.png", "convergence.png"]


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """`torchplan solve --plot DIR --json` on one problem in both modes; returns (DIR, JSON output)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("solve")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["solve", *QUICK, "--mode", "single", "--max-iter", "60", "--gains", "0.5", "0.1",
                   "--plot", str(out), "--json"])
    assert rc == 0
    return out, json.loads(buf.getvalue())


def test_solve_plot_writes_a_loadable_result_and_figures(solved):
    out, doc = solved
    for name in ["result.json"] + FIGURES:
        assert (out / name).stat().st_size > 0, name
    for name in FIGURES:
        assert plt.imread(out / name).shape[:2] == (500, 700)  # 7 x 5 in at 100 dpi
    res = PlanResult.load(out / "result.json")
    (row,) = doc["results"]  # the JSON on stdout is still the plan
    assert res.lam[0].tolist() == row["lam"] and res.status_labels() == [row["status"]] == ["converged"]
    assert res.history is not None and res.info["T"] == 300.0
    assert isinstance(res.info["system"], tp.ContainerShip) and isinstance(res.info["basis"], tp.ShipBasis)


def test_plot_command_draws_the_saved_plan(solved, tmp_path, monkeypatch, capsys):
    out, _ = solved
    monkeypatch.setattr(plt, "close", lambda *a, **k: None)  # keep the figures to inspect their artists
    before = set(plt.get_fignums())
    assert main(["plot", str(out / "result.json"), "--out", str(tmp_path), "--prefix", "p_"]) == 0
    assert "wrote 4 files" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted("p_" + n for n in FIGURES)
    figs = [plt.figure(n) for n in sorted(set(plt.get_fignums()) - before)]
    route, states, rudder, conv = figs
    res = PlanResult.load(out / "result.json")
    tr = res.trajectory()
    (line,) = [ln for ln in route.axes[0].get_lines() if ln.get_label() == "#0 converged"]
    np.testing.assert_allclose(line.get_xdata(), tr.x[0, :, 1].numpy(), rtol=0, atol=1e-9)  # east
    np.testing.assert_allclose(line.get_ydata(), tr.x[0, :, 0].numpy(), rtol=0, atol=1e-9)  # north
    # the route ends at the saved end point, which is within tol of the target
    end = np.array([line.get_ydata()[-1], line.get_xdata()[-1]])
    assert np.abs(end - np.array([991.5, 20.0])).max() < 1e-5
    texts = [t.get_text() for t in route.axes[0].get_legend().get_texts()]
    assert "hull outline every 150 s (to scale)" in texts and "target" in texts
    assert "target n_d = 991.5 m" in [t.get_text() for t in states.axes[0].get_legend().get_texts()]
    (delta,) = [ln for ln in rudder.axes[0].get_lines() if ln.get_label() == "#0 converged"]
    t_u = torch.as_tensor(np.asarray(delta.get_xdata()), dtype=torch.float64)
    np.testing.assert_allclose(delta.get_ydata(), res.controls(t_u)[0, :, 1].numpy(), rtol=0, atol=1e-15)
    (err,) = [ln for ln in conv.axes[0].get_lines() if ln.get_label() == "#0 converged"]
    np.testing.assert_array_equal(err.get_ydata(), res.history.error_norm[:, 0].numpy())


def test_plot_errors_are_one_line_with_exit_code_2(tmp_path, capsys, solved):
    out, _ = solved
    assert main(["plot", str(tmp_path / "missing.json")]) == 2
    assert "torchplan plot: error: RESULT: cannot read" in capsys.readouterr().err
    (tmp_path / "x.json").write_text(json.dumps({"results": []}))
    assert main(["plot", str(tmp_path / "x.json")]) == 2
    assert "is not a saved plan" in capsys.readouterr().err
    assert main(["plot", str(out / "result.json"), "--samples", "5", "--out", str(tmp_path)]) == 2
    assert "samples: expected indices in 0..0" in capsys.readouterr().err
    # a plan of another system: no ship figures
    basis = tp.FourierBasis(2, 1, omega=2 * math.pi)
    res = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask([0.5, 0.2, 0.1])], [0.0, 0.0, 0.0], [0.5, 0, 0, 0.1, 0, 0],
                  1.0, gains=(0.3,), max_iter=1, integrator=tp.Integrator(step_size=0.05))
    res.save(tmp_path / "uni.json")
    assert main(["plot", str(tmp_path / "uni.json"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "container ship" in err and "Unicycle" in err and err.count("\n") == 1


@pytest.mark.parametrize("args", [[], ["{res}", "--samples", "x"], ["{res}", "--samples", "-1"], ["{tmp}"],
                                  ["{tmp}/nope.json"], ["{tmp}/text.json"], ["{res}", "--out", "{tmp}/file/sub"],
                                  ["{res}", "--bogus"]], ids=lambda a: " ".join(a) or "(none)")
def test_malformed_plot_arguments(args, solved, tmp_path, capsys):
    out, _ = solved
    (tmp_path / "text.json").write_text("not json")
    (tmp_path / "file").write_text("a file, not a folder")
    argv = ["plot", *[a.replace("{res}", str(out / "result.json")).replace("{tmp}", str(tmp_path)) for a in args]]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and err[0].startswith("torchplan"), err
    assert not list(tmp_path.glob("*.png"))
