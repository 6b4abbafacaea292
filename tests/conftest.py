import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from estimators import FastBackend, SolveResult
from estimators.kernel import _compiler
from estimators.measurements import Motion, Ranges

#: the fast backend compiles its kernels only where a C compiler is (else it runs on CasADi's VM)
requires_compiler = pytest.mark.skipif(_compiler() is None, reason="no C compiler on this machine")


def subset(obj, index):
    """The vehicles ``index`` of a batched Motion or Ranges."""
    if isinstance(obj, Motion):
        return Motion(obj.displacement[index], obj.covariance[index])
    return Ranges(*(getattr(obj, f)[index] for f in ("range", "sigma", "anchor", "depth_difference", "offset", "mask")))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


class FailingBackend:
    """Stands in for a solver that blows up (NaN) for vehicle 1; the others solve normally. A
    batch of one (the MHE solving that vehicle again from another start) blows up too."""

    def __init__(self, inner=None):
        self.inner = inner if inner is not None else FastBackend()

    def solve(self, problem, z0, p):
        result = self.inner.solve(problem, z0, p)
        z, cost = result.z.copy(), result.cost.copy()
        row = 1 if len(z) > 1 else 0
        z[row], cost[row] = np.nan, np.nan
        return SolveResult(z, result.converged, result.iterations, cost)


@pytest.fixture
def cli_error(capsys):
    """``cli_error(argv)``: runs ``coop-auv ARGV``, checks it exits with status 2 after one line on
    stderr and no traceback, and returns that line."""
    from agents.cli import main

    def run(argv):
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        err = capsys.readouterr().err
        assert exit_info.value.code == 2, err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        return err.strip()

    return run


class StopAt(BaseCallback):
    """Ctrl-C once training has reached ``steps``."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps:
            raise KeyboardInterrupt
        return True
