"""Properties of the exact engine that need no oracle."""

import dataclasses

import numpy as np
import pytest

import study
from study import linear
from study.model_spec import Numerics

PAPER_GAINS = study.load_model().published_gains


def test_inside_the_play_the_physical_model_transmits_no_torque(model):
    r = study.simulate(model, "pi", PAPER_GAINS, "physical")
    inside = r.mode == 0
    assert inside.sum() > 100 and r.metrics["n_switches"] > 2
    assert np.all(r.Ts[inside] == 0.0)
    assert np.all(np.abs(r.theta_b[inside]) <= r.params["alpha_rad"] * (1 + 1e-12))
    assert np.all(r.theta_b[r.mode == 1] == r.params["alpha_rad"])


def test_switch_log_matches_trajectory(model):
    r = study.simulate(model, "pi", PAPER_GAINS, "deadzone")
    assert len(r.switch_times) == r.metrics["n_switches"]
    assert np.all(np.diff(r.switch_times) > 0)
    assert set(r.switch_modes) <= {-1, 0, 1}
    # deadzone switches are where |theta_d| crosses alpha
    a = r.params["alpha_rad"]
    at = np.isin(r.t, r.switch_times)
    assert np.allclose(np.abs(r.theta_d[at]), a, rtol=0, atol=1e-13)


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback"])
@pytest.mark.parametrize("bm", ["deadzone", "physical"])
def test_a_vanishing_play_agrees_with_no_backlash(model, variant, bm):
    r0 = study.simulate(model, variant, PAPER_GAINS, "none")
    r1 = study.simulate(model, variant, PAPER_GAINS, bm, backlash_deg=1e-9)
    for k in ("itae", "iae", "ise", "itse"):
        assert r1.metrics[k] == pytest.approx(r0.metrics[k], rel=1e-6)
    assert r1.metrics["overshoot_pct"] == pytest.approx(r0.metrics["overshoot_pct"], abs=1e-4)


def test_population_equals_single_runs_bit_for_bit(model):
    rng = np.random.default_rng(1)
    G = np.array(PAPER_GAINS) * rng.uniform(0.7, 1.3, size=(12, 4))
    df = study.evaluate(model, "pi", G, "physical")
    for i in (0, 5, 11):
        m = study.simulate(model, "pi", G[i], "physical").metrics
        assert list(df.columns[4:]) == list(m)  # every metric and diagnostic, in the response's order
        for k in m:
            assert df[k].iloc[i] == m[k] or (m[k] is None and np.isnan(df[k].iloc[i])), k
    # order of the population does not change any row
    df2 = study.evaluate(model, "pi", G[::-1], "physical")
    assert np.array_equal(df["itae"].to_numpy(), df2["itae"].to_numpy()[::-1], equal_nan=True)


@pytest.mark.parametrize("variant,bm,load_nm", [("pi", "physical", 0.0), ("parallel", "deadzone", 0.0),
                                               ("feedback", "physical", 5.0), ("parallel", "none", 0.0)])
def test_a_lone_gain_sets_deferred_metric_is_the_blocks_bit_for_bit(model, variant, bm, load_nm):
    """simulate() runs a gain set alone, its metric pieces deferred and run eight at a time (kernel.flush_pieces);
    in a population it runs in a block, its pieces added at each step: every metric the same bits."""
    rng = np.random.default_rng(7)
    G = np.array(PAPER_GAINS) * rng.uniform(0.5, 1.5, size=(9, 4))
    sc = study.Scenario.from_model(model, variant=variant, backlash_model=bm, horizon=3.0, load_step_nm=load_nm)
    df = study.evaluate(model, gains=G, scenario=sc)
    compared = 0
    for i in range(G.shape[0]):
        m = study.simulate(model, gains=G[i], scenario=sc, trajectory=False).metrics
        for k, v in m.items():
            if k in df.columns and not isinstance(v, bool) and v is not None:
                assert df[k].iloc[i] == v, (i, k)
                compared += 1
    assert compared >= 50  # most of the nine are stable: their integrals, extremes and times are compared


def test_a_repeated_call_reuses_the_setup_of_the_same_objects_only(model):
    """The engine keeps the last model and scenario's setup, and the pole test the last plant's loop parts, by
    identity: alternating settings and drives (another object each, equal ones too) gives each its own result."""
    other = dataclasses.replace(model, plant=dataclasses.replace(model.plant, Td=0.005))
    settings = [(model, dict(backlash_model="physical")), (model, dict(backlash_model="physical", backlash_deg=2.0)),
                (other, dict(backlash_model="physical")), (model, dict(backlash_model="none"))]
    scenarios = [(m, study.Scenario.from_model(m, variant="parallel", horizon=2.0, **kw)) for m, kw in settings]
    first = [study.simulate(m, scenario=sc, trajectory=False).metrics for m, sc in scenarios]
    assert len({(r["itae"], r["n_switches"]) for r in first}) == len(first)  # four different runs
    for _ in range(2):
        for (m, sc), ref in zip(scenarios + scenarios[::-1], first + first[::-1]):
            assert study.simulate(m, scenario=sc, trajectory=False).metrics == ref
            twin = dataclasses.replace(sc)  # equal, another object
            assert study.simulate(m, scenario=twin, trajectory=False).metrics == ref
    G = np.array(PAPER_GAINS) * np.array([[1.0], [1.2], [3.0]])  # the second stable with the shorter delay only
    verdicts = {id(m.plant): linear.stable_mask(m.plant, "parallel", G) for m in (model, other)}
    assert verdicts[id(model.plant)].tolist() == [True, False, False]
    assert verdicts[id(other.plant)].tolist() == [True, True, False]
    for m in (model, other, model, other):
        assert np.array_equal(linear.stable_mask(m.plant, "parallel", G), verdicts[id(m.plant)])


def test_step_refinement_converges(model):
    ref = study.simulate(dataclasses.replace(model, numerics=Numerics(h=0.0001)), "pi", PAPER_GAINS, "physical")
    r = study.simulate(model, "pi", PAPER_GAINS, "physical")
    assert r.metrics["n_switches"] == ref.metrics["n_switches"]
    assert r.metrics["itae"] == pytest.approx(ref.metrics["itae"], rel=1e-6)


def test_h_must_divide_the_delay(model):
    bad = dataclasses.replace(model, numerics=Numerics(h=0.0007))
    with pytest.raises(study.StudyError, match="does not divide the delay"):
        study.simulate(bad, "pi", PAPER_GAINS, "physical")


def test_unstable_gains_in_a_population_get_nan_metrics_not_errors(model):
    G = np.array([PAPER_GAINS, [500.0, 5000.0, 50.0, 5.0], [0.0, 0.0, 0.0, 0.0]])
    df = study.evaluate(model, "parallel", G, "physical")
    assert df["stable"].tolist()[0] and not df["stable"].tolist()[1]
    assert np.isnan(df["itae"].iloc[1]) and bool(df["diverged"].iloc[1])
    # zero gains: no torque, the load never moves, every integral is finite
    assert df["itae"].iloc[2] == pytest.approx(12.5, rel=1e-12)


def test_partial_last_step_and_other_amplitudes(model):
    r = study.simulate(model, "pi", PAPER_GAINS, "physical", horizon=1.23456)
    assert r.t[-1] == pytest.approx(1.23456, abs=1e-15)
    r2 = study.simulate(model, "pi", PAPER_GAINS, "physical", r0=2.0)
    # with a fixed play the response is not proportional to r0: the ITAE of r0 = 2 is 1.1 % below twice that of 1
    ratio = r2.metrics["itae"] / (2 * study.simulate(model).metrics["itae"])
    assert r2.params["r0"] == 2.0 and abs(ratio - 1) > 1e-3


@pytest.mark.parametrize("bm", ["deadzone", "physical"])
def test_zero_play_is_the_rigid_gear(model, bm):
    r0 = study.simulate(model, "pi", PAPER_GAINS, "none")
    r1 = study.simulate(model, "pi", PAPER_GAINS, bm, backlash_deg=0.0)
    assert r1.metrics["itae"] == r0.metrics["itae"] and r1.metrics["n_switches"] == 0
    assert not r1.metrics["chattering"]


def test_chattering_is_capped_and_flagged_never_a_loop(model):
    capped = dataclasses.replace(model, numerics=dataclasses.replace(model.numerics, max_switches_per_step=1))
    # a play of 1e-6 degree: the gear crosses it twice within single steps
    r = study.simulate(capped, "pi", PAPER_GAINS, "physical", backlash_deg=1e-6)
    assert r.metrics["chattering"] and np.isfinite(r.metrics["itae"])
    free = study.simulate(model, "pi", PAPER_GAINS, "physical", backlash_deg=1e-6)
    assert not free.metrics["chattering"]
    # the switch the cap held back is taken at the next step: the response barely moves
    assert r.metrics["itae"] == pytest.approx(free.metrics["itae"], rel=1e-3)
    # the cap is only flagged when a step really needs more switches than it allows
    assert not study.simulate(capped, "pi", PAPER_GAINS, "physical").metrics["chattering"]


@pytest.mark.parametrize("variant, gains, slow_per_switch", [
    ("pi", PAPER_GAINS, 1), ("parallel", (72.98, 143.5, 11.18, 0.311), 2)])
def test_a_switchs_echo_is_not_a_slow_step_where_its_own_echo_needs_none(model, variant, gains, slow_per_switch):
    """One delay after a switch the inputs kink inside a step; the echo step (``kernel.echo_step``) takes it
    without the slow step's Taylor series, unless the kink's own echo is to be stored (the derivative path of
    ``parallel``). So ``pi`` takes one slow step a switch, ``parallel`` two; the accuracy tests check the
    results against the oracle."""
    from study import kernel
    from study.accumulator import N_ACC
    from study.engine import kernel_inputs, new_record, use_cached_kernel

    scenario = study.Scenario(variant=variant, backlash_model="physical", horizon=5.0)
    M, S, Rw = kernel_inputs(model, scenario, np.array([gains]))
    use_cached_kernel()  # the kernel run directly, as the engine runs it (the cached code)
    block = kernel.new_block(S.m, S.cap, int(M.K.max()))
    acc, flags, nsw = np.zeros((1, N_ACC)), np.zeros(1, np.int64), np.zeros(1, np.int64)
    kernel.run_population(M, S, Rw, block, acc, flags, nsw, new_record(0, 0))
    ist = block.lanes.ist[0]
    n = int(nsw[0])
    assert n >= 5 and flags[0] == 0
    assert ist[kernel.S_NFULL] >= 2 * n  # each switch and its echo take a full step
    assert slow_per_switch * n <= ist[kernel.S_NSLOW] <= slow_per_switch * n + 2  # + the short last step


def _delayed_data(reg, W, ja, jb):
    """Rows (2 NC, W) of the delayed interval's Hermite data of every lane, read from the block's registers:
    per signal, value, right slope and curvature at entry ``ja``, value, left slope and curvature at ``jb``."""
    from study import kernel as k

    cols = [(ja, k.RV), (ja, k.RFR), (ja, k.RSR), (jb, k.RV), (jb, k.RFL), (jb, k.RSL)]
    return np.array([reg[k.reg_at(j, sig, col, W):k.reg_at(j, sig, col, W) + W] for sig in range(2) for j, col in cols])


def _quiet_rows_reference(F, d, W, h, has_b):
    """The quiet step's map, guards and register entries of every lane, from F's rows and the delayed data d
    (:func:`_delayed_data`), in numpy (kernel's row layout; no fused multiply-adds, so equal to the emitted
    code to rounding)."""
    from study import kernel as k

    R = F.reshape(-1, W)  # row r of every lane
    NX, NC = k.NX, k.NC
    gam = R[k.L_GAM:k.L_GAM + NX * 2 * NC].reshape(2 * NC, NX, W)  # column j of GamH, entry i
    phi = R[k.L_PHI:k.L_PHI + NX * NX].reshape(NX, NX, W)
    xn = R[k.L_AFF:k.L_AFF + NX] + np.einsum("jil,jl->il", gam[:NC], d[:NC]) + np.einsum("jil,jl->il", phi,
                                                                                          R[k.L_X:k.L_X + NX])
    if has_b:
        xn = xn + np.einsum("jil,jl->il", gam[NC:], d[NC:])
    u = np.stack([d[3], d[NC + 3]])
    out = {"xn": xn}
    for g in range(3):
        ge = R[k.L_G0 + g] + np.einsum("jl,jl->l", R[k.L_G + NX * g:k.L_G + NX * (g + 1)], xn)
        if g == 2:
            ge = ge + R[k.L_WLB] * u[0] + R[k.L_WLB + 1] * u[1]
        gd = (R[k.L_GC + g] + R[k.L_GB + 2 * g] * u[0] + R[k.L_GB + 2 * g + 1] * u[1]
              + np.einsum("jl,jl->l", R[k.L_GA + NX * g:k.L_GA + NX * (g + 1)], xn))
        out[f"g{g}"] = np.stack([ge, gd])
    du = np.stack([d[4], d[NC + 4]]) / h
    for sig in range(2 if has_b else 1):
        o = k.L_SIG + sig * k.SIG_ROWS
        row = lambda r, n=1, o=o: R[o + r:o + r + n]  # noqa: E731
        v = row(k.SG_D)[0] + np.einsum("jl,jl->l", row(k.SG_C, NX), xn)
        f = row(k.SG_CC)[0] + (row(k.SG_CB, 2) * u).sum(0) + np.einsum("jl,jl->l", row(k.SG_CA, NX), xn)
        sv = (row(k.SG_CAC)[0] + (row(k.SG_CAB, 2) * u).sum(0) + (row(k.SG_CB, 2) * du).sum(0)
              + np.einsum("jl,jl->l", row(k.SG_CAA, NX), xn))
        out[f"reg{sig}"] = np.stack([v, h * f, h * h * sv])
    return out


@pytest.mark.parametrize("W", [1, 8])
@pytest.mark.parametrize("has_b", [False, True])
def test_the_emitted_quiet_step_computes_the_map_guards_and_register_entries(W, has_b):
    # the emitted code (kernel._quiet_rows) indexes F's rows and the registers' entries itself: checked here
    # against the formulas, on random rows and registers, for a lone lane (scalars) and a block (vectors of four
    # lanes); what it must not touch stays put
    from study import kernel as k

    rng = np.random.default_rng(W + 2 * has_b)
    m = 4
    F = rng.standard_normal(k.N_LROWS * W)
    if W == 1:  # a lane alone reads its ends from their matrix, as load_slot lays it out (zero off the chains)
        F[k.END_COPY[:, 0]] = F[k.END_COPY[:, 1]]
        F[k.END_ZERO] = 0.0
    reg = rng.standard_normal((m + 3) * k.REG_COLS * W)
    ja, jb, w = 2, 3, 0  # the delayed interval's entries and the new grid point's (the ring of m + 2, as run_block's)
    h = 1.5e-3
    before, reg_before = F.copy(), reg.copy()
    k.lanes_map(F, reg, ja, jb, w, h, has_b, (0.0,) * W)
    ref = _quiet_rows_reference(before, _delayed_data(reg_before, W, ja, jb), W, h, has_b)
    R = F.reshape(-1, W)
    np.testing.assert_allclose(R[k.L_XN:k.L_XN + k.NX], ref["xn"], rtol=1e-12, atol=1e-12)
    for g in range(3):
        np.testing.assert_allclose(R[k.L_GE + 2 * g:k.L_GE + 2 * g + 2], ref[f"g{g}"], rtol=1e-12, atol=1e-12)
    written = set()
    for sig in range(2 if has_b else 1):
        for q, cols in enumerate([(k.RV,), (k.RFL, k.RFR), (k.RSL, k.RSR)]):  # left = right limits
            for col in cols:
                o = k.reg_at(w, sig, col, W)
                np.testing.assert_allclose(reg[o:o + W], ref[f"reg{sig}"][q], rtol=1e-12, atol=1e-12)
                written.update(range(o, o + W))
    kept = [i for i in range(reg.size) if i not in written]
    np.testing.assert_array_equal(reg[kept], reg_before[kept])
    written = {*range(k.L_XN, k.L_XN + k.NX), *range(k.L_GE, k.L_GE + 6)}
    kept = [r for r in range(k.N_LROWS) if r not in written]
    np.testing.assert_array_equal(R[kept], before.reshape(-1, W)[kept])


def _quiet_flags_reference(F, reg, jr, t_echo, smooth_at, bound, may_be_quiet, W):
    """Rows L_Q, L_TURN, L_STALE of every lane by lanes_quiet's tests as Python writes them (NaN included), and
    the count of live lanes that are not quiet."""
    from study import kernel as k

    R = F.reshape(-1, W)
    q_all, turn_all, stale, busy = np.zeros(W), np.zeros(W), R[k.L_STALE].copy(), 0
    for lane in range(W):
        def r(row, lane=lane):
            return float(R[row, lane])

        def e(sig, col, lane=lane):
            return float(reg[k.reg_at(jr, sig, col, W) + lane])

        kink = (e(0, k.RFL) != e(0, k.RFR)) | (e(1, k.RFL) != e(1, k.RFR))
        q = (may_be_quiet and r(k.L_LIVE) != 0.0 and not (r(k.L_FST + k.F_KNEXT) < t_echo) and not r(k.L_GE) >= 0.0
             and not r(k.L_GE + 2) >= 0.0 and not (smooth_at and kink) and abs(r(k.L_XN)) <= bound
             and abs(r(k.L_XN + 1)) <= bound)
        turns = any(r(k.L_GS + 2 * g + 1) > 0.0 and r(k.L_GE + 2 * g + 1) < 0.0 for g in range(2))
        q_all[lane], turn_all[lane] = float(q), float(q and turns)
        stale[lane] = 1.0 if q and not turns else stale[lane]  # a turning lane's: after its graze test
        busy += r(k.L_LIVE) != 0.0 and not q
    return q_all, turn_all, stale, busy


@pytest.mark.parametrize("W", [1, 8])
def test_the_emitted_quiet_test_is_the_tests_as_python_writes_them(W):
    # kernel.lanes_quiet_flags emits lanes_quiet's tests as vector code: every lane's verdict must be the Python
    # comparisons' (NaN included), over rows drawn so that each test passes and fails, for a lone lane and a block
    from study import kernel as k

    rng = np.random.default_rng(11 + W)
    m, jr, h, bound = 4, 3, 1.5e-3, 1e3
    n_quiet = 0
    for trial in range(300):
        F = rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0, 2e3, -2e3, np.nan], size=k.N_LROWS * W,
                       p=[0.3, 0.15, 0.05, 0.15, 0.1, 0.05, 0.05, 0.15])
        R = F.reshape(-1, W)
        R[k.L_GE] = rng.choice([-1.0, 0.0, 1.0, np.nan], size=W, p=[0.85, 0.05, 0.05, 0.05])  # mostly quiet
        R[k.L_GE + 2] = rng.choice([-1.0, 0.0, 1.0, np.nan], size=W, p=[0.85, 0.05, 0.05, 0.05])
        R[k.L_XN:k.L_XN + 2] = rng.choice([0.5, -0.5, 2e3, np.nan], size=(2, W), p=[0.45, 0.45, 0.05, 0.05])
        R[k.L_LIVE] = rng.choice([1.0, 0.0, np.nan], size=W, p=[0.9, 0.05, 0.05])
        R[k.L_FST + k.F_KNEXT] = rng.choice([np.inf, 0.001, 0.01, np.nan], size=W, p=[0.8, 0.08, 0.07, 0.05])
        reg = rng.choice([0.25, 0.5, np.nan], size=(m + 3) * k.REG_COLS * W, p=[0.6, 0.3, 0.1])
        for sig in range(2):  # left and right slopes mostly equal: smooth signals
            same = rng.random(W) < 0.8
            a, b = k.reg_at(jr, sig, k.RFL, W), k.reg_at(jr, sig, k.RFR, W)
            reg[b:b + W] = np.where(same, reg[a:a + W], reg[b:b + W])
        t_echo = (trial % 7 - m + 1) * h
        smooth_at, may_be_quiet = trial % 3 != 0, trial % 11 != 0
        F_before = F.copy()
        busy = k.lanes_quiet_flags(F, reg, jr, t_echo, smooth_at, bound, may_be_quiet, (0.0,) * W)
        q, turn, stale, busy_ref = _quiet_flags_reference(F_before, reg, jr, t_echo, smooth_at, bound, may_be_quiet, W)
        assert busy == busy_ref
        R = F.reshape(-1, W)
        np.testing.assert_array_equal(R[k.L_Q], q)
        np.testing.assert_array_equal(R[k.L_TURN], turn)
        np.testing.assert_array_equal(R[k.L_STALE], stale, strict=True)
        kept = [r for r in range(k.N_LROWS) if r not in (k.L_Q, k.L_TURN, k.L_STALE)]
        np.testing.assert_array_equal(R[kept], F_before.reshape(-1, W)[kept])
        n_quiet += int(q.sum())
    assert 0.2 * 300 * W < n_quiet < 0.8 * 300 * W  # both verdicts, often


@pytest.mark.parametrize("variant", ["pi", "parallel"])
def test_a_slots_rows_are_its_maps_and_guards_in_the_lanes_layout(variant):
    # load_slot copies kernel.slot_rows' rows of the new slot into a lane at each switch: they must be the rows the
    # emitted quiet step reads (the layout of _quiet_rows_reference), for every slot, the loaded ones included
    from study import kernel as k
    from study.engine import kernel_inputs

    model = study.load_model()
    sc = study.Scenario.from_model(model, variant=variant, backlash_model="physical", horizon=3.0, load_step_nm=2.0)
    M = kernel_inputs(model, sc, np.array([model.published_gains]))[0]
    assert M.slot_rows.shape == (M.Phi.shape[0], k.N_SLOT_ROWS) and M.Phi.shape[0] == 6
    NX, NC = k.NX, k.NC
    for s in range(M.Phi.shape[0]):
        R = np.full(k.N_LROWS, np.nan)
        R[k.L_PHI:k.L_SIG] = M.slot_rows[s]
        np.testing.assert_array_equal(R[k.L_PHI:k.L_PHI + NX * NX].reshape(NX, NX).T, M.Phi[s])  # column by column
        np.testing.assert_array_equal(R[k.L_GAM:k.L_GAM + NX * 2 * NC].reshape(2 * NC, NX).T, M.GamH[s])
        np.testing.assert_array_equal(R[k.L_AFF:k.L_AFF + NX], M.aff[s])
        guards = [(M.G[s, g], M.g0[s, g], M.GA[s, g], M.GB[s, g], M.Gc[s, g]) for g in range(2)]
        guards.append((M.WLA[s], M.WLc[s], M.A[s, 1], M.B[s, 1], M.c[s, 1]))  # the third: wl's curvature and slope
        for g, (G, g0, GA, GB, Gc) in enumerate(guards):
            np.testing.assert_array_equal(R[k.L_G + NX * g:k.L_G + NX * (g + 1)], G)
            np.testing.assert_array_equal(R[[k.L_G0 + g, k.L_GC + g]], [g0, Gc])
            np.testing.assert_array_equal(R[k.L_GA + NX * g:k.L_GA + NX * (g + 1)], GA)
            np.testing.assert_array_equal(R[k.L_GB + 2 * g:k.L_GB + 2 * g + 2], GB)
        np.testing.assert_array_equal(R[k.L_WLB:k.L_WLB + 2], M.WLB[s])


@pytest.mark.parametrize("W", [1, 8])
@pytest.mark.parametrize("has_b", [False, True])
def test_a_switch_loads_the_rows_that_differ_and_leaves_them_as_a_full_load(W, has_b):
    # at a switch load_slot copies only the rows that differ between the two slots (kernel.slot_moves), and
    # without a derivative path none of input b's: every row the quiet step then reads must be a full load's,
    # for every pair of the six slots (a load step), and the other lanes' rows untouched
    import numba

    from study import kernel as k
    from study.engine import kernel_inputs

    @numba.njit
    def load_slot(F, W, l, M, Rw, s, s_from, has_b):  # the gain set's rows cut in compiled code, as the kernel does
        k.load_slot(F, W, l, M, k.gain_rows(Rw, 1), s, s_from, has_b)

    model = study.load_model()
    sc = study.Scenario.from_model(model, variant="parallel", backlash_model="physical", horizon=3.0, load_step_nm=2.0)
    G = np.array(model.published_gains) * np.array([[1.0] * 4, [0.8, 1.2, 0.9, 1.1]])
    M, _S, Rw = kernel_inputs(model, sc, G)
    n_slots = M.slot_rows.shape[0]
    b_rows = [*range(k.L_GAM + k.NX * k.NC, k.L_GAM + 2 * k.NX * k.NC), *range(k.L_SIG + k.SIG_ROWS, k.L_END)]
    read = [r for r in range(k.L_PHI, k.N_LROWS) if has_b or r not in b_rows]
    if not has_b and W == 1:  # the ends' matrix holds b's rows too: its lanes of b are computed, not stored
        read = [r for r in read if r < k.L_END or (r - k.L_END) % k.N_ENDS < 9]
    rng = np.random.default_rng(5)
    l = W - 1
    n_moved = []
    for s_from in range(n_slots):
        for s in range(n_slots):
            F = rng.standard_normal(k.N_LROWS * W)
            full = F.copy()
            load_slot(F, W, l, M, Rw, s_from, -1, has_b)
            before = F.copy()
            load_slot(F, W, l, M, Rw, s, s_from, has_b)
            load_slot(full, W, l, M, Rw, s, -1, has_b)
            R, R_full, R_before = F.reshape(-1, W), full.reshape(-1, W), before.reshape(-1, W)
            np.testing.assert_array_equal(R[read, l], R_full[read, l])
            np.testing.assert_array_equal(R[:, :l], R_before[:, :l])
            n_moved.append(int(np.sum(R[:k.L_SIG, l] != R_before[:k.L_SIG, l])))
    assert max(n_moved) < k.N_SLOT_ROWS and min(n_moved) == 0  # fewer rows than a full load; none within a slot


@pytest.mark.parametrize("variant", ["pi", "parallel"])
def test_a_gain_sets_derived_rows_as_the_kernel_reads_them_are_its_rows_times_each_slots_matrices(variant):
    # engine._rows lays every derived row of a gain set out in one row of Rows.Pa (Pb) and kernel.gain_rows cuts
    # it into the (slot, width) views the pieces index: each must be the product it stands for, in every slot
    # (a load step: six slots). The views are copied out in compiled code: the kernel's pieces run without
    # numba's memory manager, and returned to Python as they are, a view would come back as the array it views
    import numba

    from study import engine
    from study import kernel as k

    @numba.njit
    def derived_rows(Rw, i):
        C = k.gain_rows(Rw, i)
        return ((C.Ca.copy(), C.Dar, C.CaA.copy(), C.CaB.copy(), C.Cac.copy(), C.CaAA.copy(), C.CaAB.copy(),
                 C.CaAc.copy()),
                (C.Cb.copy(), C.Dbr, C.CbA.copy(), C.CbB.copy(), C.Cbc.copy(), C.CbAA.copy(), C.CbAB.copy(),
                 C.CbAc.copy()))

    model = study.load_model()
    sc = study.Scenario.from_model(model, variant=variant, backlash_model="physical", load_step_nm=2.0)
    G = np.array(model.published_gains) * np.array([[1.0, 1.0, 1.0, 1.0], [0.8, 1.2, 0.9, 1.1], [1.3, 0.7, 1.1, 0.9]])
    p, D, M, T, S = engine._setup(model, sc)
    Rw = engine._rows(sc, p, T, G)
    A, B, c = D.A, D.B, D.c
    assert A.shape[0] == 6
    Ac = np.einsum("sij,sj->si", A, c)
    for i in range(G.shape[0]):
        for (Cx, D0, CA, CB, Cc, CAA, CAB, CAc), (Cr, Dr) in zip(derived_rows(Rw, i),
                                                                [(Rw.Ca[i], Rw.Dar[i]), (Rw.Cb[i], Rw.Dbr[i])]):
            np.testing.assert_array_equal(Cx, Cr)
            assert D0 == Dr
            expected = [(CA, Cx @ A), (CB, np.einsum("j,sjk->sk", Cx, B)), (Cc, np.einsum("j,sj->s", Cx, c)),
                        (CAA, Cx @ (A @ A)), (CAB, np.einsum("j,sjk->sk", Cx, A @ B)), (CAc, np.einsum("j,sj->s", Cx, Ac))]
            for got, want in expected:
                assert got.shape == want.shape
                np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13 * max(1.0, np.abs(want).max()))


@pytest.mark.slow
def test_a_process_that_compiles_the_kernel_gets_the_bits_of_one_that_finds_it_cached(cold_wheel, tmp_path):
    # a fresh compile and a cached load differed in the last bits (gain set 15 of these: engine.use_cached_kernel);
    # a process on an empty cache must give the bits of one after it. The first is the installed wheel's cold
    # start (tests/coldstart.py, run beside the suite: the kernel's first compile), the second runs here
    import subprocess

    from coldstart import BITS_CODE

    cold = cold_wheel["bits"]
    assert cold["returncode"] == 0, cold["stderr"]
    assert cold["stdout"].split() == ["False", "True"]  # it found no kernel, and ran the cached one
    r = subprocess.run([cold_wheel["python"], "-c", BITS_CODE, str(tmp_path / "acc.npy")], cwd=cold_wheel["work"],
                       env=cold_wheel["env"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["True", "True"]
    np.testing.assert_array_equal(np.load(cold_wheel["acc_cold"]), np.load(tmp_path / "acc.npy"))


def test_the_kernel_takes_arguments_of_one_type_signature(model):
    """``engine.run_kernel`` calls the kernel's compiled entry point past numba's dispatcher, which would
    otherwise type its 63 arrays at every call: right only while the engine's arguments have one type
    signature, whatever the model, scenario, population and record. A drive of other parameters and step,
    every variant and backlash model, a load step, populations of 1 and 11, with and without a trajectory."""
    from study import engine, kernel
    from study.accumulator import N_ACC
    from study.engine import kernel_inputs, new_record

    study.simulate(model, "pi", PAPER_GAINS, "physical", trajectory=False)  # the entry point picked
    assert engine._kernel_entry is not None and engine._kernel_entry is not kernel.run_population  # numba 0.68
    other = dataclasses.replace(model, numerics=Numerics(h=0.0005),
                                plant=dataclasses.replace(model.plant, Td=0.004, Jl=2 * model.plant.Jl))
    G = np.array(PAPER_GAINS) * np.linspace(0.8, 1.2, 11)[:, None]
    cases = [(model, study.Scenario(variant=v, backlash_model=b, horizon=0.3), G[:1], new_record(0, 0))
             for v in ("pi", "parallel", "feedback", "series") for b in ("none", "deadzone", "physical")]
    cases += [(other, study.Scenario(variant="parallel", backlash_model="physical", horizon=0.3), G, new_record(0, 0)),
              (model, study.Scenario(variant="pi", backlash_model="physical", horizon=0.3, load_step_nm=-0.5,
                                     load_step_time_s=0.15), G[:1], new_record(500, 100))]
    want = None
    for mdl, sc, gains, rec in cases:
        M, S, Rw = kernel_inputs(mdl, sc, gains)
        args = (M, S, Rw, engine._block(S, M), np.zeros((len(gains), N_ACC)), np.zeros(len(gains), np.int64),
                np.zeros(len(gains), np.int64), rec)
        types = tuple(kernel.run_population.typeof_pyval(a) for a in args)
        want = types if want is None else want
        assert types == want, (sc, [i for i, (a, b) in enumerate(zip(types, want)) if a != b])
    assert engine._entry_point(kernel.run_population, args) is engine._kernel_entry


@pytest.mark.parametrize("n", [1, 16, 17, 300])  # a few gains are compared in Python, many by numpy
@pytest.mark.parametrize("bad, message", [(np.nan, "finite"), (np.inf, "finite"), (-1e-300, ">= 0"),
                                          (2e12, "at most 1e\\+12")])
def test_a_bad_gain_anywhere_in_a_population_is_refused(n, bad, message):
    from study.errors import StudyError
    from study.simulation import check_gains

    G = np.tile(np.array(PAPER_GAINS), (n, 1))
    assert check_gains(G).shape == (n, 4)
    for at in ((0, 0), (n - 1, 3), (n // 2, 1)):
        B = G.copy()
        B[at] = bad
        with pytest.raises(StudyError, match=message):
            check_gains(B)
