"""companion.kernels: after start-up the control step compiles nothing (a first-encounter compile stalled a step 49.6 s)."""

from companion.kernels import compile_kernels, signatures
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools.run_scenario import run


def test_that_after_compile_kernels_an_encounter_with_faster_traffic_compiles_no_kernel():
    compile_kernels()
    before = signatures()
    # overtaken from astern at 1.2x our top speed: COLREGs band, the cone QP, the escape look-ahead, the allocation
    res = run(load_scenario("config/scenarios/encounters_fast/astern_12_o0.toml"), load_settings())
    rules = {r for outs in res.outputs.values() for o in outs for r in o.rules.values()}
    assert any(o.avoidance is not None for outs in res.outputs.values() for o in outs), "no avoidance step ran"
    assert any(r.startswith("17(b)/2(b): look-ahead escape") for r in rules), sorted(rules)
    after = signatures()
    new = {k: sorted(after[k] - before.get(k, frozenset())) for k in after if after[k] - before.get(k, frozenset())}
    assert new == {}


def test_that_signatures_sees_the_kernels_of_the_step():
    sig = signatures()
    for name in ("companion.qp._planar_kernel", "companion.guidance.cone_kernel.cone_qp",
                 "companion.guidance.cone_kernel.cone_qp_packed", "companion.pilot._least_ttc",
                 "companion.control.allocation._allocate_packed",
                 "companion.control.pd_allocation._pd_allocate", "companion.control.pd_allocation._pd_allocate_via_into",
                 "companion.guidance.colregs._manoeuvre_turn_into", "companion.vessel._rk4",
                 "companion.tracking._predicted_discs",
                 "companion.tracking._gate_update"):
        assert sig[name], name   # compiled by compile_kernels (the session's conftest called it)
