"""The logger's routing rules (mkm_ros.logging.routing) without a ROS graph."""
from mkm_ros.logging.routing import Role, Route, Router

SIM, OPT = '/simulator', '/optimizer'
OURS, THEIRS, STRAY = b'ours-process', b'other-bench', b'stray-proc'
MS = 1_000_000


def start(run_id, bench=None, kind='final', stamp_s=0.0, n=100, dt=1e-3):
    event = {'run_id': run_id, 'event': 'start', 'kind': kind, 'stamp_s': stamp_s,
             'n_samples': n, 'dt_s': dt}
    if bench is not None:
        event['bench_id'] = bench
    return event


def end(event):
    return {**event, 'event': 'end'}


def test_only_this_benchs_events_progress_and_results_are_kept():
    router = Router('bench_a', record_evaluations=False)
    ours, theirs = start('r1', 'bench_a'), start('r9', 'bench_b')
    assert router.route(Role.EVENT, SIM, OURS, 10, payload=ours).route is Route.WRITE
    dropped = router.route(Role.EVENT, SIM, THEIRS, 11, payload=theirs)
    assert dropped.route is Route.DROP and "bench 'bench_b'" in dropped.why
    assert router.route(Role.EVENT, SIM, STRAY, 12, payload=start('r5')).route is Route.DROP
    assert router.route(Role.TAGGED, OPT, OURS, 13, payload={'bench_id': 'bench_a'}).route \
        is Route.WRITE
    assert router.route(Role.TAGGED, OPT, THEIRS, 14, payload={'bench_id': 'bench_b'}).route \
        is Route.DROP
    assert router.route(Role.TAGGED, OPT, STRAY, 15, payload={'iteration': 1}).route \
        is Route.DROP  # no bench field counts as '' (a hand-run graph)
    assert router.route(Role.TAGGED, OPT, STRAY, 16, payload=None).route is Route.DROP
    assert router.route(Role.EVENT, SIM, OURS, 17, payload=None).why == 'unreadable run event'


def test_an_empty_bench_id_is_a_bench_like_any_other():
    router = Router('', record_evaluations=False)
    assert router.route(Role.EVENT, SIM, OURS, 10, payload=start('r1')).route is Route.WRITE
    assert router.route(Role.EVENT, SIM, THEIRS, 11, payload=start('r2', '')).route \
        is Route.WRITE
    assert router.route(Role.EVENT, SIM, STRAY, 12, payload=start('r3', 'x')).route \
        is Route.DROP


def test_samples_go_to_their_own_simulators_run_and_never_to_another_benchs():
    """Two simulators on one topic publish at the same times; each sample follows its
    publisher's events, the other bench's are dropped at once."""
    router = Router('bench_a', record_evaluations=False)
    router.route(Role.EVENT, SIM, OURS, 100, payload=start('a1', 'bench_a', n=10))
    router.route(Role.EVENT, SIM, THEIRS, 100, payload=start('b1', 'bench_b', n=10))
    for k in range(10):
        t, stamp = 100 + k, k * MS
        ours = router.route(Role.STATE, SIM, OURS, t, stamp, settle=False)
        assert (ours.route, ours.run_id) == (Route.WRITE, 'a1')  # certain: announced range
        theirs = router.route(Role.STATE, SIM, THEIRS, t, stamp, settle=False)
        assert theirs.route is Route.DROP and 'another bench' in theirs.why
    # past the announced range and before any later event: wait, then settle by time
    late = router.route(Role.STATE, SIM, OURS, 120, 50 * MS, settle=False)
    assert late.route is Route.WAIT
    router.route(Role.EVENT, SIM, OURS, 130, payload=end(start('a1', 'bench_a', n=10)))
    assert router.route(Role.STATE, SIM, OURS, 120, 50 * MS).run_id == 'a1'
    outside = router.route(Role.STATE, SIM, OURS, 140, 60 * MS, settle=True)
    assert outside.route is Route.DROP and 'outside every run' in outside.why


def test_samples_of_a_namespace_follow_that_namespaces_events():
    router = Router('', record_evaluations=False)
    router.route(Role.EVENT, SIM, OURS, 100, payload=start('a1', n=5))
    assert router.route(Role.STATE, '/simulator_2', OURS, 101, 0, settle=False).route \
        is Route.WAIT
    assert router.route(Role.STATE, '/simulator_2', OURS, 101, 0, settle=True).route \
        is Route.DROP
    assert router.route(Role.STATE, SIM, OURS, 101, 0).run_id == 'a1'


def test_evaluation_runs_are_dropped_unless_asked_for():
    for keep in (False, True):
        router = Router('', record_evaluations=keep)
        event = start('e1', kind='evaluation', n=5)
        decision = router.route(Role.EVENT, SIM, OURS, 10, payload=event)
        assert (decision.route is Route.WRITE) == keep and decision.run_id == 'e1'
        sample = router.route(Role.STATE, SIM, OURS, 11, 0)
        assert (sample.route is Route.WRITE) == keep and sample.run_id == 'e1'


def test_untagged_topics_wait_for_their_source_then_follow_it():
    router = Router('bench_a', record_evaluations=False)
    assert router.route(Role.UNTAGGED, '/', OURS, 1).route is Route.WAIT
    router.route(Role.EVENT, SIM, OURS, 2, payload=start('a1', 'bench_a'))
    assert router.route(Role.UNTAGGED, '/', OURS, 1).route is Route.WRITE
    router.route(Role.TAGGED, OPT, THEIRS, 3, payload={'bench_id': 'bench_b'})
    assert router.route(Role.UNTAGGED, '/', THEIRS, 4).route is Route.DROP
    assert router.route(Role.UNTAGGED, '/', STRAY, 5, settle=True).route is Route.DROP
    # a source that stayed silent until settled is dropped at once from then on ...
    assert router.route(Role.UNTAGGED, '/', STRAY, 6).route is Route.DROP
    # ... until it tags a payload of this bench
    router.route(Role.TAGGED, OPT, STRAY, 7, payload={'bench_id': 'bench_a'})
    assert router.route(Role.UNTAGGED, '/', STRAY, 8).route is Route.WRITE
    router.route(Role.TAGGED, OPT, STRAY, 9, payload={'bench_id': 'bench_b'})
    assert router.sources[STRAY] is True  # once ours, stays ours


def test_a_simulator_that_never_says_its_bench_is_dropped_at_once_after_the_first_wait():
    router = Router('bench_a', record_evaluations=False)
    assert router.route(Role.STATE, SIM, STRAY, 10, 0).route is Route.WAIT
    first = router.route(Role.STATE, SIM, STRAY, 10, 0, settle=True)
    assert first.route is Route.DROP and 'tagged nothing' in first.why
    assert router.route(Role.STATE, SIM, STRAY, 11, MS).route is Route.DROP  # no more waiting
    router.route(Role.EVENT, SIM, STRAY, 20, payload=start('s1', 'bench_a'))
    assert router.route(Role.STATE, SIM, STRAY, 21, 0).run_id == 's1'  # it said: ours now
