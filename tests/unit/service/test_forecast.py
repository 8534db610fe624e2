"""The forecast's parts: a request's path and plan, the parallelism bounds, the stage clock."""

import time

import pytest

from service.forecast import MAX_CALIBRATION, Costs, Forecast, Path, StageClock


def test_a_path_runs_the_stages_its_options_ask_for() -> None:
    assert Path(False, False, False).stages() == ("receiving", "decoding", "forward",
                                                  "respond")
    assert Path(True, True, True).stages() == ("receiving", "decoding", "detection", "forward",
                                               "refinement", "mesh")
    assert Path(True, True, False).label == "detection+refine"
    assert Path(False, False, True).label == "boxes+mesh"


def test_a_plan_is_views_times_each_stage_and_once_for_the_answer() -> None:
    costs = Costs()
    costs.observe("detection", 0.5, 10)  # 0.05 a view
    costs.observe("respond", 0.002, 1)
    costs.observe("detection", 1.0, 10)  # moving average: 0.8 x 0.05 + 0.2 x 0.1
    plan = costs.plan(Path(True, False, False), 4)
    assert plan == pytest.approx({"receiving": 0.0, "decoding": 0.0, "detection": 4 * 0.06,
                                  "forward": 0.0, "respond": 0.002})


def test_a_pool_is_bounded_by_its_parallelism_and_the_rest_is_the_calibrations() -> None:
    f = Forecast(cores=2, prepare_threads=1)
    f.costs.observe("detection", 1.0, 1, wall_s=1.5)  # its thread waited for a core
    assert f.seconds({"detection": 1.0}, {}) == pytest.approx(1.0)  # one thread, one core
    f.seed_calibration(3.0)  # what was forecast at 1 s took 3 s
    assert f.seconds({"detection": 1.0}, {}) == pytest.approx(3.0)
    f.calibrate(0.5, 0.01)  # forecast short, its wall mostly fixed delays: not counted
    assert f.calibration == pytest.approx(3.0)
    for _ in range(20):  # requests behind queues, at 1.5 s a second: it learns them
        f.calibrate(3.0, 2.0)
    assert f.calibration == pytest.approx(1.5, rel=0.05)
    f.calibrate(1e6, 1.0)  # bounded
    assert f.calibration == MAX_CALIBRATION
    assert f.serial({"detection": 1.0}) == pytest.approx(1.0)  # the ideal, uncalibrated


def test_the_forecast_is_the_tightest_of_the_cpu_and_the_pools() -> None:
    f = Forecast(cores=2, prepare_threads=2, forward_cores=2)
    assert f.ideal({"detection": 1.0, "forward": 1.0}) == pytest.approx(1.0)  # 2 CPU s, 2 cores
    f1 = Forecast(cores=16, prepare_threads=2, forward_cores=2)
    assert f1.ideal({"detection": 1.0, "forward": 1.0}) == pytest.approx(0.5)  # 2 threads
    assert f1.ideal({"refinement": 3.0}) == pytest.approx(3.0)  # one inference thread
    assert f1.serial({"detection": 1.0, "forward": 1.0}) == pytest.approx(1.5)


def test_a_request_behind_a_queue_is_done_after_the_bound_and_its_own_chain() -> None:
    f = Forecast(cores=2, prepare_threads=2, forward_cores=2)
    ahead = {"detection": 3.0, "forward": 3.0}  # 6 CPU s ahead: 3 s on 2 cores
    own = {"detection": 0.2, "forward": 0.2}  # its chain: 0.2 + 0.2 / 2 cores
    assert f.until(ahead, own) == pytest.approx((6.4 / 2) + 0.3)
    assert f.until({}, own) == pytest.approx(0.3)  # nothing ahead: its chain alone
    f.seed_calibration(2.0)
    assert f.seconds(ahead, own) == pytest.approx(2.0 * 3.5)


def test_the_stage_clock_counts_this_threads_cpu_by_stage() -> None:
    clock = StageClock({"detection": "decoding"})
    clock.mark("decoding")
    start = time.thread_time()
    while time.thread_time() - start < 0.02:
        pass
    clock.mark("detection")  # renamed: counted as decoding
    time.sleep(0.05)  # not CPU
    spent = clock.stop()
    assert list(spent) == ["decoding"]
    cpu, wall = spent["decoding"]
    assert 0.02 <= cpu < 0.05 and wall >= cpu + 0.05  # the sleep: wall, not CPU
    with pytest.raises(ValueError, match="not a cost stage"):
        StageClock().mark("queue")
