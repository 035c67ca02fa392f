"""The fixed-rate runner (npgmv_robotics.loop.realtime): the same samples as simulate, paced to
wall-clock time, with deadline misses counted. The machine is shared: wall-clock figures are
checked loosely (the period's median within 20 % of Ts), counts and shapes exactly."""

import os
import signal
import threading
import time
import warnings

import numpy as np
import pytest

from npgmv_robotics.errors import ConfigError, Notice
from npgmv_robotics.loop.realtime import TimingReport, run_realtime
from npgmv_robotics.loop.reference import Reference
from npgmv_robotics.loop.simulate import simulate
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller


@pytest.fixture(scope="module")
def setup():
    return Setup.from_config(load_config("paper-two-link", ["trajectory.settle_s=0"]))


def head(reference: Reference, n: int) -> Reference:
    """The first n samples of a reference."""
    return Reference(reference.ts, reference.q[:n], reference.v[:n], reference.a[:n])


class Slow:
    """A controller that sleeps `delay_s` in every step."""

    def __init__(self, inner, delay_s):
        self.inner, self.delay_s = inner, delay_s
        self.name, self.preview_samples = inner.name, inner.preview_samples

    def reset(self):
        self.inner.reset()

    def step(self, q, preview):
        time.sleep(self.delay_s)
        return self.inner.step(q, preview)


class Blocking:
    """A driver-shaped plant whose apply blocks for the duration, as a bus driver does."""

    def __init__(self, plant):
        self.plant = plant

    def reset(self, q0, v0):
        self.plant.reset(q0, v0)

    def measure(self):
        return self.plant.measure()

    def apply(self, tau, duration):
        self.plant.apply(tau, duration)
        time.sleep(duration)

    def state(self):
        return self.plant.state()


class Bus(Blocking):
    """A driver-shaped plant with its own bus clock: apply returns at the bus's next cycle."""

    def reset(self, q0, v0):
        self.plant.reset(q0, v0)
        self.t0 = time.perf_counter()

    def apply(self, tau, duration):
        self.plant.apply(tau, duration)
        now = time.perf_counter()
        cycle = self.t0 + (np.floor((now - self.t0) / duration) + 1) * duration
        time.sleep(max(cycle - time.perf_counter(), 0.0))


def test_same_trajectory_as_simulate_paced_to_wall_clock(setup):
    reference = head(setup.reference, 500)  # 1 s at Ts = 2 ms
    controller = build_controller(setup.config, setup.robot)
    offline = simulate(setup.plant, controller, reference, setup.loop)
    t = time.perf_counter()
    result, report = run_realtime(setup.plant, controller, reference, setup.loop)
    elapsed = time.perf_counter() - t
    np.testing.assert_allclose(result.q, offline.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.tau, offline.tau, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(result.t, offline.t)
    np.testing.assert_array_equal(result.q_ref, offline.q_ref)
    assert result.step_time_s.shape == (500,)
    # paced: it takes at least the reference's duration
    assert result.wall_s >= reference.duration_s and elapsed >= reference.duration_s
    assert isinstance(report, TimingReport)
    assert report.samples == report.reference_samples == 500 and report.stopped is None
    assert report.paced and report.blas_threads == 1
    assert abs(report.period_us.median - 2000.0) <= 0.2 * 2000.0
    for stats in (
        report.period_us,
        report.step_us,
        report.command_us,
        report.sample_us,
        report.wakeup_us,
    ):
        assert 0 <= stats.min <= stats.median <= stats.p99 <= stats.max
    assert report.step_us.median <= report.command_us.median <= report.sample_us.median
    assert 0 <= report.misses <= 500 and report.worst_lateness_us >= 0
    assert (report.misses == 0) == (report.worst_lateness_us == 0)
    assert report.starts_s.shape == report.step_s.shape == report.sample_s.shape == (500,)
    np.testing.assert_allclose(report.step_s, result.step_time_s)
    d = report.as_dict()
    assert d["samples"] == 500 and d["period_us"]["median"] == report.period_us.median
    assert "starts_s" not in d
    text = report.format()
    assert "\n" not in text and "period median" in text and "deadline" in text


@pytest.mark.parametrize("overrun", ["skip", "catch_up"])
def test_a_slow_controller_misses_its_deadlines(setup, overrun):
    ts = setup.reference.ts
    reference = head(setup.reference, 12)
    controller = Slow(build_controller(setup.config, setup.robot), 3 * ts)
    result, report = run_realtime(setup.plant, controller, reference, setup.loop, overrun=overrun)
    assert result.q.shape == (12, 2) and report.samples == 12
    assert report.misses == 12  # every sample takes more than 3 Ts
    assert report.worst_lateness_us >= 2 * ts * 1e6
    assert report.step_us.min >= 3 * ts * 1e6
    assert report.period_us.median >= 3 * ts * 1e6
    if overrun == "skip":  # each late sample loses the slots it overran: 3 of them at least
        assert report.skipped_slots >= 3 * 11
    else:  # the grid is never skipped: lateness grows by about 2 Ts a sample
        assert report.skipped_slots == 0
        assert report.worst_lateness_us >= 2 * 11 * ts * 1e6
    assert "deadline miss" in report.format()


def test_stop_ends_at_a_sample_boundary(setup):
    reference = head(setup.reference, 200)
    controller = build_controller(setup.config, setup.robot)
    done = threading.Event()
    calls = []

    def stop():
        calls.append(1)
        if len(calls) == 25:
            done.set()
        return done.is_set()

    result, report = run_realtime(setup.plant, controller, reference, setup.loop, stop=stop)
    assert report.samples == 25 and result.q.shape == (25, 2) and result.t.shape == (25,)
    assert "stop()" in report.stopped and "25 of 200 samples" in report.format()
    offline = simulate(setup.plant, controller, reference, setup.loop)
    np.testing.assert_allclose(result.q, offline.q[:25], rtol=0, atol=1e-12)


def test_ctrl_c_ends_the_run_cleanly(setup):
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("SIGINT has a non-default handler here")
    reference = head(setup.reference, 200)
    controller = build_controller(setup.config, setup.robot)

    class Interrupting(Blocking):
        n = 0

        def apply(self, tau, duration):
            self.plant.apply(tau, duration)
            Interrupting.n += 1
            if Interrupting.n == 10:
                os.kill(os.getpid(), signal.SIGINT)

    result, report = run_realtime(Interrupting(setup.plant), controller, reference, setup.loop)
    assert report.samples == 10 and result.q.shape == (10, 2)
    assert "Ctrl-C" in report.stopped
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_blocking_driver_keeps_the_clock(setup):
    reference = head(setup.reference, 40)
    controller = build_controller(setup.config, setup.robot)
    result, report = run_realtime(Bus(setup.plant), controller, reference, setup.loop, pace=False)
    assert not report.paced and report.wakeup_us is None and report.skipped_slots == 0
    assert abs(report.period_us.median - 2000.0) <= 0.2 * 2000.0  # the bus's, not twice it
    assert report.apply_us.median > report.command_us.median  # apply is where it waits
    assert "apply (the plant's wait)" in report.format()
    offline = simulate(setup.plant, controller, reference, setup.loop)
    np.testing.assert_allclose(result.q, offline.q, rtol=0, atol=1e-12)
    with pytest.warns(Notice, match="pace=False"):  # a blocking apply paced by the runner
        run_realtime(Blocking(setup.plant), controller, head(reference, 10), setup.loop)


def test_rt_priority_is_granted_or_refused_with_a_notice_and_restored(setup):
    if not hasattr(os, "sched_getscheduler"):
        pytest.skip("no sched_setscheduler here")
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    controller = build_controller(setup.config, setup.robot)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, report = run_realtime(
            setup.plant, controller, head(setup.reference, 10), setup.loop, rt_priority=10
        )
    refused = [w for w in caught if "SCHED_FIFO" in str(w.message)]
    assert report.scheduler == "SCHED_FIFO 10" or refused
    assert report.scheduler in report.format()
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def test_bad_arguments(setup):
    controller = build_controller(setup.config, setup.robot)
    reference = head(setup.reference, 5)
    with pytest.raises(ConfigError, match="period_s"):
        run_realtime(setup.plant, controller, reference, setup.loop, period_s=0.0)
    with pytest.raises(ConfigError, match="overrun"):
        run_realtime(setup.plant, controller, reference, setup.loop, overrun="later")
    with pytest.raises(ConfigError, match="rt_priority"):
        run_realtime(setup.plant, controller, reference, setup.loop, rt_priority=100)
