"""The forecast's parts: a request's path and plan, the parallelism bounds, the stage clock."""

import time

import pytest

from service.forecast import MAX_SLOPE, Calibration, Costs, Forecast, Path, StageClock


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
    for _ in range(10):
        for ideal in (0.5, 1.0, 2.0, 3.0):  # each took 1.5 s a second and 0.3 s more
            f.calibration.observe(ideal, 1.5 * ideal + 0.3)
    assert f.seconds({"detection": 1.0}, {}) == pytest.approx(1.8, rel=0.1)
    assert f.serial({"detection": 1.0}) == pytest.approx(1.0)  # the ideal, uncalibrated


def test_the_calibration_is_a_line_through_what_requests_took() -> None:
    c = Calibration()
    assert (c.slope, c.delay_s, c.wall(2.0)) == (1.0, 0.0, 2.0)  # nothing learned: the ideal
    c.observe(0.6, 0.9)  # one request: the slope's prior, the rest a delay
    assert c.slope == pytest.approx(1.0) and c.delay_s == pytest.approx(0.3)
    for _ in range(10):  # a burst's requests, behind queues from 0.2 to 3.4 ideal s
        for ideal in (0.2, 1.0, 1.8, 2.6, 3.4):
            c.observe(ideal, 0.9 * ideal + 0.3)
    # what the old ratio of sums would say at 3.4 s: 1.09 x; the line: 0.9 x + 0.3
    assert c.slope == pytest.approx(0.9, abs=0.03) and c.delay_s == pytest.approx(0.3, abs=0.05)
    assert c.wall(3.4) == pytest.approx(3.36, abs=0.05)
    for _ in range(500):  # a closed loop: requests all alike; the burst forgotten, but the
        c.observe(0.6, 0.9)  # slope stays near its prior, not fitted to one point's noise
    assert c.slope == pytest.approx(1.0, abs=0.1) and c.wall(0.6) == pytest.approx(0.9, abs=0.01)
    for _ in range(100):  # a mixed closed loop: cheap and dear requests behind the same queue
        c.observe(0.5, 0.7)  # take the same wall: their spread of ideals is not a slope (at a
        c.observe(0.8, 0.7)  # prior's weight of 1 s^2 the slope came out 0.47; a burst missed)
    assert c.slope > 0.85
    for _ in range(100):
        c.observe(1.0, 1e6)
        c.observe(2.0, 0.0)
    assert c.slope == 1.0 / MAX_SLOPE and c.delay_s <= 10.0  # bounded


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
    for ideal in (1.0, 5.0):
        f.calibration.observe(ideal, 2.0 * ideal)
    assert f.seconds(ahead, own) == pytest.approx(2.0 * 3.5, rel=0.05)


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


def test_a_fresh_calibration_follows_the_warm_up_until_requests_tell_otherwise() -> None:
    c = Calibration()
    c.seed([(0.5, 0.75), (1.0, 1.5)])  # the warm-up ran 1.5 s an ideal second
    assert c.seed_ratio == pytest.approx(1.5) and c.wall(4.0) == pytest.approx(6.0, rel=0.05)
    for _ in range(300):  # a closed loop of requests all alike, at 0.3 s over the ideal
        c.observe(0.6, 0.9)
    assert c.slope == pytest.approx(1.0, abs=0.05)  # the prior has given way to 1
