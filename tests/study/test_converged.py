"""The RTI-against-IPOPT flights of the ES-HPC-MPC page: the same numbers as flying them by hand,
kept in a store and read back, and a changed flight flown again."""

import pytest

import eshpc
from eshpc.study.converged import rti_against_converged

pytestmark = pytest.mark.slow


def _by_hand(solver: str) -> float:
    from eshpc.control.mpc import BaselineMpc
    from eshpc.reference.flatness import flat_reference
    from eshpc.study.metrics import payload_rmse

    params = eshpc.SystemParams()
    ref = flat_reference(params, eshpc.Lissajous(peak_speed=2.4, duration=4.0))
    push = [eshpc.StepForce(0.6, (1, 0, 0), start=0.02, duration=0.5)]
    r = eshpc.simulate(BaselineMpc(params, ref, verbose=False, solver=solver), ref.state(0.0), 0.1,
                       plant=eshpc.Plant(params, disturbances=push))
    return payload_rmse(r, ref), len(r.controller["t"])


def test_flights_match_flying_them_by_hand_and_are_stored(tmp_path):
    from eshpc.study.trial_store import TrialStore

    store = TrialStore(tmp_path / "conv", "rti-vs-ipopt")
    got = rti_against_converged(0.1, 0.02, controllers=("baseline",), store=store)
    assert set(got) == {"baseline"} and set(got["baseline"]) == {"rti", "ipopt"}
    for solver in ("rti", "ipopt"):
        rmse, steps = _by_hand(solver)
        res = got["baseline"][solver]
        assert res["rmse_m"] == rmse and res["steps"] == steps and res["failures"] == 0
        assert res["median_step_ms"] > 0 and res["first_error"] is None
    # the converged solution and the one-step RTI are different controllers: not the same numbers
    assert got["baseline"]["rti"]["rmse_m"] != got["baseline"]["ipopt"]["rmse_m"]
    assert store.saved == 2 and store.reused == 0
    again = rti_against_converged(0.1, 0.02, controllers=("baseline",), store=store)
    assert again == got and store.reused == 2 and store.saved == 2
    other = rti_against_converged(0.1, 0.02, controllers=("baseline",), magnitude=0.3, store=store)
    assert store.saved == 4 and other["baseline"]["rti"]["rmse_m"] != got["baseline"]["rti"]["rmse_m"]


@pytest.mark.parametrize("kw, msg", [
    (dict(controllers=("geometric",)), "unknown controller"),
    (dict(controllers=()), "controllers is empty"),
    (dict(duration=-1.0), "duration"),
    (dict(push_start=float("nan")), "push_start"),
    (dict(direction=(1.0, 0.0)), "3 components"),
    (dict(jobs=0), "jobs"),
])
def test_bad_arguments_are_refused_before_flying(kw, msg):
    args = dict(duration=0.1, push_start=0.0) | kw
    with pytest.raises(ValueError, match=msg):
        rti_against_converged(args.pop("duration"), args.pop("push_start"), **args)
