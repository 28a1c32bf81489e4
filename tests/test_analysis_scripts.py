"""The analysis scripts in benchmarks/: wall_contacts (where a policy touches the walls), policy_noise,
wall_clearance and speed_gap; and the helpers of three benchmarks/experiments scripts (sac_options_256,
sac_narrow_products_256, sac_stacked_critics_256, snapshot_average)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest


def _script(name, folder="benchmarks"):
    """<folder>/<name>.py as a module (the folders are not packages)."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module



wall_contacts = _script("wall_contacts")


def _narrow():
    return _script("sac_narrow_products_256", "benchmarks/experiments")


def test_contact_steps_group_by_place_and_name_the_outer_wall():
    T, C = 12, 2
    s = np.tile(np.arange(T, dtype=float)[:, None] * 10.0, (1, C))  # 10 m per step
    s[:, 1] += 1000.0  # car 1 is elsewhere on the lap
    hit = np.zeros((T, C), bool)
    hit[2:5, 0] = True  # one contact of 3 steps at s = 20 m
    hit[7, 0] = True  # a second one 50 m later: same place (within 60 m)
    hit[3, 1] = True  # car 1: one step at s = 1030 m
    kappa = np.full((T, C), 0.01)  # left-hand bend, R = 100 m
    d = np.where(np.arange(C) == 0, -4.0, 4.0)[None, :].repeat(T, 0)  # car 0 right (outer), car 1 left (inner)
    v = np.full((T, C), 40.0)
    a_lat = np.full((T, C), 19.62)
    out = wall_contacts.places(None, s, d, hit, v, kappa, a_lat)
    assert [p["s_m"] for p in out] == [20.0, 1030.0]
    assert [(p["contacts"], p["steps"], p["wall"]) for p in out] == [(2, 4, "outer"), (1, 1, "inner")]
    assert out[0]["speed_kmh"] == 144.0 and out[0]["radius_m"] == 100.0 and out[0]["lat_acc_g"] == 2.0


def test_a_contact_on_a_straight_names_the_side_and_no_radius():
    s = np.array([[0.0], [10.0]])
    out = wall_contacts.places(None, s, np.ones((2, 1)), np.array([[True], [False]]),
                               np.full((2, 1), 30.0), np.zeros((2, 1)), np.zeros((2, 1)))
    assert out[0]["radius_m"] is None and out[0]["wall"] == "left"


policy_noise = _script("policy_noise")


def test_policy_noise_stats_see_a_saturated_throttle():
    mean = np.array([[0.1, 3.0], [-0.1, 3.0], [0.0, 2.0]])
    std = np.array([[0.05, 0.5], [0.07, 0.5], [0.06, 0.4]])
    steer, throttle = policy_noise.stats(mean, std)
    assert steer["action"] == "steer" and steer["median_std"] == 0.06 and steer["saturated_frac"] == 0.0
    assert throttle["saturated_frac"] == round(2 / 3, 3)  # tanh(3) = 0.995 > 0.99, tanh(2) = 0.964
    # -log(1 - tanh(3)^2) = 2 (log cosh 3) = 4.61 nats: a saturated throttle squashes away entropy.
    assert throttle["median_squash_nats"] == round(2 * np.log(np.cosh(3.0)), 2)
    assert steer["median_squash_nats"] == round(2 * np.log(np.cosh(0.1)), 2)


wall_clearance = _script("wall_clearance")


def test_wall_clearance_stats_count_contacts_and_near_misses():
    clear = np.array([[0.0, 0.05], [0.2, 0.4], [1.0, 3.0], [2.0, 0.3]])
    rho = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    s = wall_clearance.stats(clear, rho)
    assert s["car_steps"] == 8 and s["contact_frac"] == 0.125
    assert (s["within_0.1m_frac"], s["within_0.25m_frac"], s["within_0.5m_frac"]) == (0.25, 0.375, 0.625)
    assert s["clearance_pct_m"]["50"] == 0.35


def test_the_scripts_trace_a_saved_policy_with_the_car_and_substeps_it_was_trained_with(tmp_path, monkeypatch):
    import jax

    import gtsjax.evaluation as ev
    from gtsjax.rl import networks as nets
    from gtsjax.rl.policy import save_policy
    from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

    actor = nets.actor_init(jax.random.key(3), OBS_DIM, 2, (16, 16))
    save_policy(tmp_path, actor, ObsNormalizer.identity(),
                {"algo": "sac", "hidden": [16, 16], "action_scale": [0.5236, 1.0],
                 "config": {"wall_friction": 0.6, "substeps": 4}})
    seen, envs = [], []
    orig = ev.time_trial_params
    monkeypatch.setattr(ev, "time_trial_params",
                        lambda *a, **kw: seen.append(kw["vehicle"]) or envs.append(a[0]) or orig(*a, **kw))
    clear, rho = wall_clearance.rollout(tmp_path, "procedural:1", cars=2, steps=wall_clearance.SKIP + 20)
    assert clear.shape == rho.shape == (20, 2) and np.all(np.isfinite(clear))
    track, s, d, hit, v, kappa, a_lat = wall_contacts.contact_steps(tmp_path, "procedural:1", cars=2,
                                                                     steps=wall_contacts.SKIP + 20)
    assert s.shape == hit.shape == (20, 2) and track.name.startswith("procedural")
    assert len(seen) == 2 and all(abs(float(vp.wall_friction) - 0.6) < 1e-6 for vp in seen)
    assert [e.substeps for e in envs] == [4, 4]  # and the physics substeps it was trained with
    # speed_gap: the policy as above, and the AI in the same car with the same substeps
    import gtsjax.opponents as opp
    drove, drive = [], opp.drive_laps
    monkeypatch.setattr(opp, "drive_laps", lambda *a, **kw: drove.append(kw) or drive(*a, **kw))
    (s, v, d), ai, track = speed_gap.traces(tmp_path, "procedural:1", cars=2, steps=speed_gap.SKIP + 20)
    assert s.shape == v.shape == d.shape == (20, 2) and len(seen) == 3
    assert abs(float(drove[0]["vehicle"].wall_friction) - 0.6) < 1e-6 and drove[0]["substeps"] == 4
    assert ai[0].size > 100 and np.all(ai[1] > 5.0)  # the AI's flying laps, at speed


speed_gap = _script("speed_gap")


def test_speed_gap_charges_each_stretch_the_time_its_slower_speed_costs():
    from gtsjax.track import make_track

    a = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
    track = make_track(100.0 * np.stack([np.cos(a), np.sin(a)], 1), np.full(400, 6.0), np.full(400, 6.0))
    L = float(track.length)
    s_ai = (np.arange(1000) + 0.5) * L / 1000  # mid-step samples: none on a stretch's edge
    s_pol = (np.arange(900) + 0.5) * 0.75 * L / 900  # the last quarter never driven
    out = speed_gap.gap_table(track, (s_pol, np.full(900, 30.0), np.full(900, 2.0)),
                              (s_ai, np.full(1000, 40.0), np.full(1000, -1.0)), bins=4)
    seg = L / 4
    rows = out["rows"]
    assert [r["lost_s"] for r in rows[:3]] == [round(seg / 30 - seg / 40, 3)] * 3
    assert rows[3]["lost_s"] is None and rows[3]["policy_kmh"] is None and rows[3]["samples"] == [0, 250]
    assert out["stretches_counted"] == 3 and out["lost_s"] == round(3 * (seg / 30 - seg / 40), 2)
    json.loads(json.dumps(out), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))  # strict JSON
    assert out["policy_lap_estimate_s"] == round(3 * seg / 30, 2) and out["ai_lap_estimate_s"] == round(3 * seg / 40, 2)
    assert (rows[0]["policy_kmh"], rows[0]["ai_kmh"]) == (108.0, 144.0)
    assert (rows[0]["policy_offset_m"], rows[0]["ai_offset_m"]) == (2.0, 1.0)
    assert abs(rows[0]["radius_m"] - 100.0) < 1.0  # the circle's radius, from the track's curvature
    assert (out["policy_offset_median_m"], out["ai_offset_median_m"]) == (2.0, 1.0)


def test_program_text_of_two_compiles_from_different_lines_is_equal_and_a_different_program_is_not():
    # Session 24's `program_differs` hashed the raw text, whose source locations name the call
    # site: every variant "differed", even the default compiled again.
    import jax
    import jax.numpy as jnp

    mod = _script("sac_options_256", "benchmarks/experiments")
    x = jnp.ones((8,))
    a = jax.jit(lambda v: jnp.sin(v) * 2.0).lower(x).compile().as_text()
    b = jax.jit(lambda v: jnp.sin(v) * 2.0).lower(x).compile().as_text()
    c = jax.jit(lambda v: jnp.cos(v) * 2.0).lower(x).compile().as_text()
    assert a != b  # the raw texts name different source lines
    assert mod.program_text(a) == mod.program_text(b)
    assert mod.program_text(a) != mod.program_text(c)
    assert "metadata=" not in mod.program_text(a) and "sine" in mod.program_text(a)


def test_narrow_product_variants_compute_the_networks_they_replace():
    # sac_narrow_products_256 times its variants as the same update: they must be the same functions.
    import jax
    import jax.numpy as jnp

    from gtsjax.rl import networks as nets

    mod = _narrow()
    ka, kc, ko, kx = jax.random.split(jax.random.key(3), 4)
    obs, act = jax.random.normal(ko, (5, 7)), jax.random.uniform(kx, (5, 2), minval=-1, maxval=1)
    actor = nets.actor_init(ka, 7, 2, (16, 16))
    # one component's bias past LOG_STD_MAX, so the clip has to be there too
    actor["log_std"]["b"] = actor["log_std"]["b"] + jnp.array([0.3, nets.LOG_STD_MAX + 3.0])
    critic = nets.critic_init(kc, 7, 2, (16, 16))
    feats = nets.critic_obs_features(critic, obs)
    np.testing.assert_allclose(mod._critic_apply_features_fma(critic, feats, act),
                               nets.critic_apply_features(critic, feats, act), rtol=1e-5, atol=1e-6)
    for got, want in zip(mod._actor_apply_one_head(actor, obs), nets.actor_apply(actor, obs)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


_HLO = """HloModule m

%fused_computation (p: f32[4]) -> f32[4] {
  %p = f32[4]{0} parameter(0)
  %s = f32[4]{0} sine(%p)
  ROOT %m = f32[4]{0} multiply(%s, %s)
}

%ynn_body (a: f32[4,4], b: f32[4,4]) -> f32[4,4] {
  %a = f32[4,4]{1,0} parameter(0)
  %b = f32[4,4]{1,0} parameter(1)
  ROOT %d = f32[4,4]{1,0} dot(%a, %b), lhs_contracting_dims={1}, rhs_contracting_dims={0}
}

%branch_true (t: (f32[4,4])) -> (f32[4,4]) {
  %t = (f32[4,4]{1,0}) parameter(0)
  %x = f32[4,4]{1,0} get-tuple-element(%t), index=0
  %ynn_fusion.1 = f32[4,4]{1,0} fusion(%x, %x), kind=kCustom, calls=%ynn_body, backend_config={"fusion_config":{"kind":"__ynn_fusion"}}
  %dot.2 = f32[4,4]{1,0} dot(%ynn_fusion.1, %x), lhs_contracting_dims={1}, rhs_contracting_dims={0}
  ROOT %r = (f32[4,4]{1,0}) tuple(%dot.2)
}

%branch_false (t.1: (f32[4,4])) -> (f32[4,4]) {
  %t.1 = (f32[4,4]{1,0}) parameter(0)
  %x.1 = f32[4,4]{1,0} get-tuple-element(%t.1), index=0
  %copy.3 = f32[4,4]{1,0} copy(%x.1)
  ROOT %r.1 = (f32[4,4]{1,0}) tuple(%copy.3)
}

ENTRY %main (p0: f32[4], p1: f32[4,4], c: pred[]) -> f32[4,4] {
  %p0 = f32[4]{0} parameter(0)
  %p1 = f32[4,4]{1,0} parameter(1)
  %c = pred[] parameter(2)
  %fusion.4 = f32[4]{0} fusion(%p0), kind=kLoop, calls=%fused_computation
  %tup = (f32[4,4]{1,0}) tuple(%p1)
  %conditional.5 = (f32[4,4]{1,0}) conditional(%c, %tup, %tup), true_computation=%branch_true, false_computation=%branch_false
  ROOT %g = f32[4,4]{1,0} get-tuple-element(%conditional.5), index=0
}
"""


def test_kernel_count_takes_both_branches_and_leaves_out_fusion_bodies_and_parameters():
    kernels = _narrow().kernels
    # fusion.4, the true branch's YNNPACK fusion and dot, the false branch's copy; not the sine and
    # multiply inside fusion.4, nor the dot inside the YNNPACK fusion
    want = {"kernels": 4, "ynn_products": 1, "eigen_products": 1}
    assert kernels(_HLO) == want
    indexed = _HLO.replace("c: pred[]", "c: s32[]").replace("%c = pred[]", "%c = s32[]").replace(
        "true_computation=%branch_true, false_computation=%branch_false",
        "branch_computations={%branch_true, %branch_false}")
    assert kernels(indexed) == want


def test_kernel_count_of_a_compiled_conditional_finds_the_product_in_its_branch():
    import jax
    import jax.numpy as jnp

    kernels = _narrow().kernels
    x = jnp.ones((64, 64))
    plain = kernels(jax.jit(lambda v: jnp.sin(v) * 2.0).lower(x).compile().as_text())
    branched = kernels(jax.jit(lambda v: jax.lax.cond(v[0, 0] > 0, lambda u: jnp.tanh(u @ u), lambda u: u,
                                                      jnp.sin(v) * 2.0)).lower(x).compile().as_text())
    assert plain["ynn_products"] + plain["eigen_products"] == 0
    assert branched["ynn_products"] + branched["eigen_products"] == 1
    assert branched["kernels"] > plain["kernels"]


def test_stacked_critic_variants_compute_the_twin_critics_they_replace():
    # sac_stacked_critics_256 times the stacked ensemble as the same update: the same Q values from
    # the same weights, stacked leaf by leaf, with the rest of the state left as it was.
    import jax
    import jax.numpy as jnp

    from gtsjax.rl import networks as nets

    mod = _script("sac_stacked_critics_256", "benchmarks/experiments")
    kc, ko, kx = jax.random.split(jax.random.key(4), 3)
    obs, act = jax.random.normal(ko, (5, 7)), jax.random.uniform(kx, (5, 2), minval=-1, maxval=1)
    critic = nets.critic_init(kc, 7, 2, (16, 12))
    tree = {"critic": critic, "count": jnp.int32(3), "other": {"w": jnp.ones((2, 2))}}
    stacked = mod.stack_members(tree)
    assert stacked["count"] == 3 and stacked["other"]["w"].shape == (2, 2)
    layers = stacked["critic"]["stacked"]["layers"]
    assert [layer["w"].shape for layer in layers] == [(2, 9, 16), (2, 16, 12), (2, 12, 1)]
    np.testing.assert_array_equal(layers[1]["b"][1], critic["members"][1]["layers"][1]["b"])
    want = nets.critic_apply(critic, obs, act)  # (2, 5)
    for features in (mod._features, mod._features_wide):
        got = mod._apply_features(stacked["critic"], features(stacked["critic"], obs), act)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_snapshot_average_writes_the_mean_of_the_k_newest_afresh_each_time(tmp_path):
    import jax
    from safetensors.numpy import load_file

    from gtsjax.rl import networks as nets
    from gtsjax.rl.policy import average_policies, save_policy
    from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

    def snapshot(i):
        meta = {"algo": "sac", "hidden": [8, 8], "action_scale": [1.0, 1.0], "transitions": 1000 * i}
        return save_policy(snaps, nets.actor_init(jax.random.key(i), OBS_DIM, 2, (8, 8)),
                           ObsNormalizer.identity(), meta, name=f"policy_{1000 * i:010d}.safetensors")

    mod = _script("snapshot_average", "benchmarks/experiments")
    snaps = tmp_path / "snapshots"
    snaps.mkdir()
    files = [snapshot(i) for i in (1, 2, 3)]
    out = mod.averaged(tmp_path, files, 2)
    assert out.name == "policy_avg2.safetensors"
    first = load_file(str(out))
    files.append(snapshot(4))  # the run went on (or another run left the file): the newest 2 are others now
    second = load_file(str(mod.averaged(tmp_path, files, 2)))
    average_policies(files[-2:], tmp_path / "want.safetensors")
    want = load_file(str(tmp_path / "want.safetensors"))
    assert second.keys() == want.keys()
    for k in want:
        np.testing.assert_array_equal(second[k], want[k], err_msg=k)
    assert any(not np.array_equal(first[k], second[k]) for k in want)  # not the stale file reused
    with pytest.raises(SystemExit, match="expected counts >= 1"):
        mod.averaged(tmp_path, files, 0)


def test_snapshot_average_running_mode_evaluates_each_snapshot_and_its_trailing_mean_and_finds_the_first_faster_clean_lap(tmp_path, monkeypatch, capsys):
    import jax
    from safetensors.numpy import load_file

    from gtsjax.rl import networks as nets
    from gtsjax.rl.policy import save_policy
    from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    for i in (1, 2, 3, 4):
        meta = {"algo": "sac", "hidden": [8, 8], "action_scale": [1.0, 1.0], "transitions": 1000 * i,
                "elapsed_s": 10.0 * i}
        save_policy(snaps, nets.actor_init(jax.random.key(i), OBS_DIM, 2, (8, 8)), ObsNormalizer.identity(), meta,
                    name=f"policy_{1000 * i:010d}.safetensors")
    mod = _script("snapshot_average", "benchmarks/experiments")
    seen = []

    key = "['actor']['torso']['layers'][0]['w']"
    w = [load_file(str(f))[key].astype(np.float64) for f in sorted(snaps.iterdir())]

    def fake_eval(path, cars):
        seen.append((Path(path).name, load_file(str(path))[key]))
        n = len(seen)
        # evaluations: snapshot 1 alone (its mean of one is not evaluated again), then each snapshot
        # alone and its mean; the 2nd snapshot's mean (3) and the 4th snapshot alone (6) beat the AI cleanly
        clean = {3: 92.0, 6: 92.5, 7: 93.5}.get(n)
        return {"lap_time_s": 95.0, "best_clean_lap_s": clean, "completed_laps": 2, "clean_laps": int(clean is not None),
                "wall_contact_per_lap_s": 0.0, "transitions": None, "ai_lap_time_s": 92.81}

    monkeypatch.setattr(mod, "evaluate_dir", fake_eval)
    rows = mod.main([str(tmp_path / "run"), "--running", "2", "--out", str(tmp_path / "rows.json"),
                     "--plot", str(tmp_path / "running.png")])
    assert [(r["policy"], r["file"][7:17], r["k"], r["elapsed_s"]) for r in rows] == [
        (p, f"{1000 * i:010d}", k, 10.0 * i) for i in (1, 2, 3, 4) for p, k in (("single", 1), ("avg2", min(2, i)))]
    assert len(seen) == 7 and [s[0] for s in seen[2::2]] == ["policy_running_avg.safetensors"] * 3
    for i, (_, got) in zip((1, 2, 3), seen[2::2]):  # the mean of snapshot i and the one before it
        np.testing.assert_allclose(got, np.mean(w[i - 1:i + 1], axis=0), rtol=1e-6)
    first = {r["policy"]: r for r in mod.first_faster_clean(rows)}
    assert (first["avg2"]["first_s"], first["avg2"]["faster_clean"], first["avg2"]["clean_laps"]) == (20.0, 1, 2)
    assert (first["single"]["first_s"], first["single"]["first_transitions"], first["single"]["evaluations"]) == (40.0, 4000, 4)
    late = {r["policy"]: r for r in mod.first_faster_clean(rows, after=2000)}  # snapshots 3 and 4 counted
    assert (late["avg2"]["evaluations"], late["avg2"]["faster_clean"], late["avg2"]["clean_laps"]) == (2, 0, 1)
    assert (late["avg2"]["first_s"], late["single"]["no_clean_lap"]) == (20.0, 1)  # the first from all evaluations
    assert (tmp_path / "running.png").stat().st_size > 10_000 and not (tmp_path / "run" / "policy_running_avg.safetensors").exists()
    capsys.readouterr()
    (tmp_path / "running.png").unlink()
    mod.main(["--from", str(tmp_path / "rows.json"), "--plot", str(tmp_path / "running.png")])  # saved rows
    table = capsys.readouterr().out
    assert "20 s, 2,000 transitions" in table and "40 s, 4,000 transitions" in table
    assert (tmp_path / "running.png").stat().st_size > 10_000
    no_ai = [dict(r, ai_lap_time_s=None) for r in rows]  # the AI's reference lap failed: no hit, no line
    assert [r["faster_clean"] for r in mod.first_faster_clean(no_ai)] == [0, 0]
    mod.plot_running(no_ai, tmp_path / "no_ai.png")
    plain = tmp_path / "plain.json"  # rows of the other mode: --after has nothing to count
    plain.write_text(json.dumps([{k: v for k, v in r.items() if k != "elapsed_s"} for r in rows]))
    for argv in (["--from", str(plain), "--after", "5"], [str(tmp_path / "run"), "--after", "5", "--out", str(plain)],
                 [str(tmp_path / "run"), "--every", "2", "--out", str(plain)]):
        with pytest.raises(SystemExit):
            mod.main(argv)
    assert "go with --running" in capsys.readouterr().err
