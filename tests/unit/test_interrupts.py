"""SIGINT and SIGTERM inside ``interrupts``: one KeyboardInterrupt, never lost, even when
the handler's exception is raised in a finaliser, where Python swallows it (what dask's
``Future.__del__`` did to a Ctrl-C in CI: the study ran on to the end, rc 0)."""

from __future__ import annotations

import signal

import pytest

from resilient_hems.interrupts import interrupts, raise_if_pending
from resilient_hems.studies import resilience as res
from resilient_hems.studies.engine import StudyInterrupted
from resilient_hems.systems import PAPER_SIZES


class _SignalledWhileFinalised:
    """An object whose finaliser receives the signal: its handler's exception is raised
    inside ``__del__`` and swallowed by Python."""

    def __init__(self, signum: int) -> None:
        self.signum = signum

    def __del__(self) -> None:
        signal.raise_signal(self.signum)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_swallowed_by_a_finaliser_is_still_pending_and_not_printed(signum, capfd):
    before = signal.getsignal(signal.SIGTERM)
    with interrupts() as seen:
        _SignalledWhileFinalised(signum)  # finalised at once: the last reference goes
        with pytest.raises(KeyboardInterrupt):
            raise_if_pending()
        assert seen() == signum
        # a second signal while closing is ignored, not a second interrupt
        signal.raise_signal(signal.SIGINT)
    assert "Exception ignored" not in capfd.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == before
    raise_if_pending()  # nothing pending once it is left


def test_no_signal_nothing_pending():
    with interrupts() as seen:
        raise_if_pending()
        assert seen() == signal.SIGINT


def test_a_study_stops_at_a_swallowed_interrupt(tmp_path):
    year = res.load_weather(res.study_base(res.ScenarioConfig()))
    spec = res.ResilienceSpec(sizes=(PAPER_SIZES["A"],), controllers=("baseline",), days=1,
                              every_days=182)
    with interrupts(), pytest.raises(StudyInterrupted) as stopped:
        _SignalledWhileFinalised(signal.SIGINT)
        res.run_resilience(spec, tmp_path, res.Engine(workers=0), weather=year)
    assert (stopped.value.stored, stopped.value.total) == (0, 3)


def test_an_interrupt_swallowed_after_the_last_loop_still_ends_the_command_as_interrupted():
    """The signal comes in a finaliser once the work is done (no loop left to raise it):
    the command still ends with the one line and 130, not 0."""
    import typer
    from typer.testing import CliRunner

    from resilient_hems.cli.resilience import interruptible

    app = typer.Typer()

    @app.command()
    @interruptible
    def work() -> None:
        _SignalledWhileFinalised(signal.SIGINT)

    result = CliRunner().invoke(app, [])
    assert result.exit_code == 130, result.output
    assert "interrupted: after the study had written its results" in " ".join(
        result.output.split())
