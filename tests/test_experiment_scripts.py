"""The experiment scripts' helpers (experiments/ is not a package: loaded from its path)."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(t, d, car, wall, overtaken=5):
    return {"travel_time_s": t, "travel_distance_m": d, "car_contact_s": car, "wall_contact_s": wall,
            "overtaken": overtaken}


def _write_eval(folder, name, setting, runs):
    """folder/name.setting.json as `gtsjax eval --scenario A|B --json` writes it."""
    from gtsjax.evaluation import overtaking_summary

    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.{setting}.json").write_text(json.dumps({"summary": overtaking_summary(runs, setting), "runs": runs}))


def test_fig45_medians_take_travel_over_finished_runs_and_contact_over_all():
    m = _load("plot_fig45").medians([_run(100.0, 5000.0, 0.5, 2.0), _run(120.0, 6000.0, 0.1, 1.0),
                                     _run(None, None, 3.0, 9.0, overtaken=4)])
    assert m == {"travel_time_s": 110.0, "travel_distance_m": 5500.0, "car_contact_s": 0.5,
                 "wall_contact_s": 2.0}
    none = _load("plot_fig45").medians([_run(None, None, 1.0, 2.0, overtaken=3)])
    assert none["travel_time_s"] is None and none["car_contact_s"] == 1.0


def test_fig45_plot_is_written_and_a_bad_evaluation_file_is_named(tmp_path):
    mod = _load("plot_fig45")
    for agent, t in (("agent1", 90.0), ("agent2", 95.0)):
        for sc in "AB":
            runs = [_run(t, 4000.0, 0.2, 1.0), _run(None, None, 0.4, 3.0, overtaken=4)]
            (tmp_path / f"{agent}.{sc}.json").write_text(json.dumps({"summary": {}, "runs": runs}))
    assert mod.main([str(tmp_path)]) == 0
    png = (tmp_path / "fig45.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    (tmp_path / "agent3.A.json").write_text(json.dumps({"runs": [{"travel_time_s": 1.0}]}))
    with pytest.raises(SystemExit, match=r"agent3\.A\.json: not a `gtsjax eval --scenario A\|B --json` output"):
        mod.main([str(tmp_path)])
    (tmp_path / "agent3.A.json").write_text(json.dumps({"summary": {"scenario": "B"}, "runs": []}))
    with pytest.raises(SystemExit, match=r"agent3\.A\.json: .*summary.scenario is 'B', the file name says 'A'"):
        mod.main([str(tmp_path)])
    with pytest.raises(SystemExit, match="not a directory"):
        mod.main([str(tmp_path / "missing")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no <agent>.A.json"):
        mod.main([str(tmp_path / "empty")])


def test_fig45_plot_of_several_seeds_pools_the_bars_and_keeps_each_seed_median(tmp_path):
    mod = _load("plot_fig45")
    for seed, wall in (("s0", 1.0), ("s1", 3.0)):
        (tmp_path / seed).mkdir()
        for agent, extra in (("curriculum", 0.0), ("standard", 1.0)):
            runs = [_run(90.0 + extra, 4000.0, 0.2, wall + extra), _run(None, None, 0.4, wall + extra + 2.0, overtaken=4)]
            (tmp_path / seed / f"{agent}.A.json").write_text(json.dumps({"summary": {}, "runs": runs}))
    (tmp_path / "s2").mkdir()  # a seed with one agent in A only, and a B setting no other seed has
    (tmp_path / "s2" / "curriculum.A.json").write_text((tmp_path / "s0" / "curriculum.A.json").read_text())
    failed = [_run(None, None, 0.1, 9.0, overtaken=2)]
    (tmp_path / "s2" / "agent10.B.json").write_text(json.dumps({"summary": {}, "runs": failed}))
    (tmp_path / "s2" / "agent2.B.json").write_text(json.dumps({"summary": {}, "runs": failed}))
    data = mod.seed_medians([mod.load(tmp_path / s) for s in ("s0", "s1", "s2")])
    pooled, per_seed = data["A"]["standard"]
    assert [m["wall_contact_s"] if m else None for m in per_seed] == [3.0, 5.0, None]
    assert pooled["wall_contact_s"] == 4.0  # median of 2, 4 (s0) and 4, 6 (s1)
    assert data["A"]["curriculum"][0]["wall_contact_s"] == 3.0  # 1, 3 (s0), 3, 5 (s1), 1, 3 (s2): pooled, not 2.67 averaged
    assert list(data["B"]) == ["agent2", "agent10"]  # natural order
    pooled, per_seed = data["B"]["agent10"]
    assert pooled["travel_time_s"] is None and per_seed[:2] == [None, None] and per_seed[2]["wall_contact_s"] == 9.0
    dirs = [str(tmp_path / s) for s in ("s0", "s1", "s2")]
    assert mod.main(dirs) == 0
    png = (tmp_path / "s0" / "fig45_seeds.png").read_bytes()  # not seed s0's own fig45.png
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000 and not (tmp_path / "s0" / "fig45.png").exists()
    with pytest.raises(SystemExit, match="s1: given twice"):
        mod.main(dirs + [str(tmp_path / "s1")])


def test_fig45_reads_an_agent_name_with_a_dot(tmp_path):
    runs = [_run(80.0, 4000.0, 0.2, 1.0)]
    (tmp_path / "agent1.seed1.A.json").write_text(json.dumps({"summary": {"scenario": "A"}, "runs": runs}))
    assert list(_load("plot_fig45").load(tmp_path)) == ["A"]
    assert list(_load("plot_fig45").load(tmp_path)["A"]) == ["agent1.seed1"]


def test_overtaking_summary_of_gtsjax_eval_counts_and_medians():
    from gtsjax.evaluation import overtaking_summary

    runs = [_run(100.0, 5000.0, 0.5, 2.0), _run(None, None, 3.0, 9.0, overtaken=4), _run(130.0, 6500.0, 0.1, 1.0)]
    assert overtaking_summary(runs, "B") == {
        "scenario": "B", "runs": 3, "all_five_passed": 2, "median_travel_time_s": 115.0,
        "median_travel_distance_m": 5750.0, "median_car_contact_s": 0.5, "median_wall_contact_s": 2.0}
    assert overtaking_summary([_run(None, None, 1.0, 2.0, overtaken=2)], "A")["median_travel_time_s"] is None


def _fake_venv(root, python_ok=True):
    """A .venv whose python only passes (or fails) the version check and whose `python` command,
    once activated, logs its arguments instead of running pip."""
    bin_dir = root / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    (bin_dir / "python").write_text(f"#!/bin/sh\nexit {0 if python_ok else 1}\n")
    (bin_dir / "python").chmod(0o755)
    (bin_dir / "activate").write_text('python() { echo "python $*" >> "$LOG"; }\n')


def _source_venv(root, spec, extra_env=None):
    import os
    import subprocess

    script = f'set -euo pipefail; set -- 1000000 cpu; . "$VENV_SH" "{spec}"; echo "$1 $2"'
    env = {**os.environ, "LOG": str(root / "log"), "VENV_SH": str(ROOT / "experiments" / "venv.sh"), **(extra_env or {})}
    return subprocess.run(["bash", "-c", script], cwd=root, capture_output=True, text=True, env=env)


def _pip_calls(root):
    log = root / "log"
    calls = log.read_text().splitlines() if log.exists() else []
    log.unlink(missing_ok=True)
    return calls


def test_venv_setup_installs_the_spec_once_and_again_only_when_the_pins_change(tmp_path):
    (tmp_path / "pyproject.toml").write_text("[project]\n")
    (tmp_path / "constraints.txt").write_text("numpy==2.4.6\n")
    _fake_venv(tmp_path)
    out = _source_venv(tmp_path, ".[test]")
    assert out.returncode == 0 and out.stdout.strip() == "1000000 cpu"  # the caller's arguments are kept
    assert _pip_calls(tmp_path) == ["python -m pip install -q pip==26.3.1",
                                    "python -m pip install -q -c constraints.txt -e .[test]"]
    assert _source_venv(tmp_path, ".[test]").returncode == 0 and _pip_calls(tmp_path) == []
    assert _source_venv(tmp_path, ".").returncode == 0 and _pip_calls(tmp_path) == []  # .[test] covers .
    (tmp_path / "constraints.txt").write_text("numpy==2.4.7\n")
    assert _source_venv(tmp_path, ".").returncode == 0
    assert _pip_calls(tmp_path)[-1] == "python -m pip install -q -c constraints.txt -e ."
    assert _source_venv(tmp_path, ".[test]").returncode == 0 and len(_pip_calls(tmp_path)) == 2  # . does not cover .[test]


def test_venv_setup_creates_a_missing_venv_with_PYTHON_and_refuses_an_old_one(tmp_path):
    (tmp_path / "pyproject.toml").write_text("[project]\n")
    (tmp_path / "constraints.txt").write_text("")
    maker = tmp_path / "fake-python"
    maker.write_text(f"#!/bin/bash\n[ \"$1\" = -c ] && exit 0\n[ \"$*\" = \"-m venv .venv\" ] && cd {tmp_path} && "
                     f"mkdir -p .venv/bin && printf '#!/bin/sh\\nexit 0\\n' > .venv/bin/python && "
                     f"chmod +x .venv/bin/python && echo 'python() {{ :; }}' > .venv/bin/activate\n")
    maker.chmod(0o755)
    out = _source_venv(tmp_path, ".", {"PYTHON": str(maker)})
    assert out.returncode == 0 and (tmp_path / ".venv" / "gtsjax-installed").read_text().endswith(" .\n")
    too_old = tmp_path / "python3.10"
    too_old.write_text("#!/bin/sh\nexit 1\n")  # fails the version check
    too_old.chmod(0o755)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    out = _source_venv(fresh, ".", {"PYTHON": str(too_old)})
    assert out.returncode == 2 and "is not Python >= 3.11" in out.stderr and not (fresh / ".venv").exists()
    old = tmp_path / "old"
    old.mkdir()
    for name in ("pyproject.toml", "constraints.txt"):
        (old / name).write_text("")
    _fake_venv(old, python_ok=False)
    out = _source_venv(old, ".")
    assert out.returncode == 2 and out.stdout == "" and "not a Python >= 3.11 venv" in out.stderr
    assert out.stderr.count("\n") == 1 and _pip_calls(old) == []


def test_every_run_script_sets_up_the_venv_itself():
    # The paper's sweeps must run on a fresh checkout like the README's two commands.
    import re

    scripts = sorted([*ROOT.glob("experiments/*.sh"), *ROOT.glob("benchmarks/*.sh"), ROOT / "tests" / "run.sh"])
    scripts = [p for p in scripts if p.name != "venv.sh"]
    assert len(scripts) >= 7
    for p in scripts:
        text = p.read_text()
        src = re.search(r"^\. experiments/venv\.sh (\S+)$", text, re.M)
        assert src, f"{p.relative_to(ROOT)} does not source venv.sh with a spec"
        assert src.group(1) == ('".[test]"' if p.name == "run.sh" else "."), p
        cd = text.find('cd "$(dirname "$0")/.."')
        assert 0 <= cd < src.start(), f"{p.relative_to(ROOT)}: venv.sh must be sourced from the repository root"
        assert ". .venv/bin/activate" not in text, p


def test_constraints_pin_every_direct_dependency_at_the_pyproject_version():
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = [*project["dependencies"], *[d for ds in project["optional-dependencies"].values() for d in ds]]
    locked = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            locked[re.sub(r"[-_.]+", "-", name).lower()] = version
    direct = [p for p in pins if not p.startswith("gtsjax")]
    assert len(direct) >= 20
    for p in direct:
        name, version = p.split("==")
        assert locked.get(re.sub(r"[-_.]+", "-", name).lower()) == version, f"constraints.txt disagrees with pyproject on {p}"


def test_venv_setup_stops_on_a_failed_install_and_leaves_no_stamp(tmp_path):
    (tmp_path / "pyproject.toml").write_text("[project]\n")
    (tmp_path / "constraints.txt").write_text("")
    _fake_venv(tmp_path)
    (tmp_path / ".venv" / "bin" / "activate").write_text(
        'python() { echo "python $*" >> "$LOG"; case "$*" in *" -e "*) return 1;; esac; }\n')
    out = _source_venv(tmp_path, ".")
    assert out.returncode == 1 and "pip install of . failed" in out.stderr and out.stdout == ""
    assert not (tmp_path / ".venv" / "gtsjax-installed").exists()


_FAKE_GTSJAX = '''#!{python}
# Stands in for `gtsjax` in the fig45 sweep test: logs each call; `train` writes a checkpoint
# whose header holds the transitions and stage index the real command would have reached, in
# chunks of 30 transitions (so a stop is not on a stage boundary); FAIL_FORK=agentK fails K's fork.
import os, sys
from pathlib import Path
a = sys.argv[1:]
opt = lambda k: a[a.index(k) + 1] if k in a else None
if a[0] == "train":
    import numpy as np
    from gtsjax.rl.checkpoint import read_metadata, save
    out, fork = Path(opt("--out")), opt("--fork-from")
    n, stop = int(opt("--total-steps")), opt("--stop-at")
    if fork and os.environ.get("FAIL_FORK") == opt("--curriculum"):
        sys.exit("fork failed")
    t = read_metadata(Path(fork) / "checkpoint.safetensors")["transitions"] if fork else min(n, -(-int(stop or n) // 30) * 30)
    ends = [n // 2, n] if opt("--curriculum") == "agent1" else [n // 3, 2 * (n // 3), n]
    stage = sum((t - 30) >= e for e in ends)  # the stage of the chunk that ended at t
    assert ("--resume" in a) == (out / "checkpoint.safetensors").exists()
    out.mkdir(parents=True, exist_ok=True)
    save(out / "checkpoint.safetensors", {{"x": np.zeros(1)}},
         metadata={{"transitions": t, "stage_index": stage, "config": {{"chunk_steps": 30, "n_sims": 1, "n_egos": 1}}}})
    call = f"train {{opt('--curriculum')}} {{t}}" + (f" fork {{Path(fork).name}}" if fork else "") + (" resume" if "--resume" in a else "")
    call += f" n-step {{opt('--n-step')}}" if "--n-step" in a else ""
else:
    call = f"eval {{Path(a[1]).name}} {{opt('--scenario')}}"
    print("{{}}")
with open(os.environ["CALLS"], "a") as f:
    f.write(call + "\\n")
'''


def _fig45_sandbox(root):
    """A copy of fig45_agents.sh whose venv.sh puts a fake `gtsjax` (and this Python) first on PATH."""
    import shutil
    import sys

    (root / "experiments").mkdir()
    shutil.copy(ROOT / "experiments" / "fig45_agents.sh", root / "experiments")
    bin_dir = root / "bin"
    bin_dir.mkdir()
    (bin_dir / "gtsjax").write_text(_FAKE_GTSJAX.format(python=sys.executable))
    (bin_dir / "gtsjax").chmod(0o755)
    (bin_dir / "python").write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')  # (a symlink would lose the venv)
    (bin_dir / "python").chmod(0o755)
    (root / "experiments" / "venv.sh").write_text(f'export PATH="{bin_dir}:$PATH"\n')
    for name in ("summarise.py", "plot_fig45.py"):
        (root / "experiments" / name).write_text("import os\nopen(os.environ['CALLS'], 'a').write('summary\\n')\n")


def _fig45(root, *args, rc=0, **env):
    import os
    import subprocess

    calls = root / "calls"
    calls.unlink(missing_ok=True)
    res = subprocess.run(["bash", str(root / "experiments" / "fig45_agents.sh"), *args], cwd=root,
                         capture_output=True, text=True,
                         env={**{k: v for k, v in os.environ.items() if k != "N_STEP"}, "CALLS": str(calls),
                              "SEED": "1", **env})
    assert res.returncode == rc, res.stderr
    return calls.read_text().splitlines()


def test_fig45_sweep_forks_agent2_from_agent1_and_agent3_from_agent2_and_runs_each_step_once(tmp_path):
    _fig45_sandbox(tmp_path)
    # N = 300: Agent2's stages 2 and 3 begin at 100 and 200; the stand-in's chunks are 30 long.
    assert _fig45(tmp_path, "300", rc=1, FAIL_FORK="agent2") == ["train agent1 120"]
    assert _fig45(tmp_path, "300", rc=1, FAIL_FORK="agent3") == [
        "train agent2 120 fork agent1",  # a failed fork is made again: Agent1's last chunk began at 90
        "train agent1 300 resume", "eval agent1 A", "eval agent1 B",
        "train agent2 210 resume"]  # to the chunk that reaches 200, still of stage 2
    assert _fig45(tmp_path, "300") == [
        "train agent3 210 fork agent2",
        "train agent2 300 resume", "eval agent2 A", "eval agent2 B",
        "train agent3 300 resume", "eval agent3 A", "eval agent3 B", "summary", "summary"]
    assert _fig45(tmp_path, "300") == ["summary", "summary"]  # all done: nothing trained or evaluated again
    # A run lost once its source is past the fork point trains from scratch.
    import shutil

    shutil.rmtree(tmp_path / "runs" / "fig45_seed1" / "agent3")
    assert _fig45(tmp_path, "300") == ["train agent3 300", "eval agent3 A", "eval agent3 B", "summary", "summary"]


def test_fig45_n_step_reaches_every_run_and_fork_of_the_sweep(tmp_path):
    # N_STEP=1 reruns (or resumes) a sweep of the one-step preset: forks must match their source.
    _fig45_sandbox(tmp_path)
    calls = _fig45(tmp_path, "300", N_STEP="2")
    trains = [c for c in calls if c.startswith("train")]
    assert len(trains) == 7 and all(c.endswith(" n-step 2") for c in trains), calls  # 2 forks, 5 trainings
    assert "train agent3 210 fork agent2 n-step 2" in trains


def test_paper_experiment_scripts_pass_n_step_to_every_training_run():
    import re

    for name in ("fig3_curriculum.sh", "table2_time_trial.sh"):
        lines = [ln for ln in (ROOT / "experiments" / name).read_text().splitlines() if re.match(r"\s*gtsjax train", ln)]
        assert lines and all('${N_STEP:+--n-step "$N_STEP"}' in ln for ln in lines), (name, lines)


def test_fig45_summary_of_several_seeds_pools_their_runs(tmp_path, capsys):
    for seed, runs in (("fig45", [_run(100.0, 5000.0, 0.5, 2.0), _run(None, None, 1.0, 4.0, overtaken=4)]),
                       ("fig45_seed1", [_run(120.0, 6000.0, 0.1, 1.0), _run(140.0, 7000.0, 0.3, 3.0)])):
        _write_eval(tmp_path / seed, "agent3", "A", runs)
    _load("summarise").fig45(tmp_path / "fig45", tmp_path / "fig45_seed1")
    rows = capsys.readouterr().out.splitlines()[2:]
    assert rows == ["| fig45: agent3 | A | 1/2 | 100.0 | 5000.0 | 0.75 | 3.0 |",
                    "| fig45_seed1: agent3 | A | 2/2 | 130.0 | 6500.0 | 0.2 | 2.0 |",
                    "| 2 sweeps pooled: agent3 | A | 3/4 | 120.0 | 6000.0 | 0.4 | 2.5 |"]


def test_fig45_rows_print_a_median_of_an_even_count_whole():
    from gtsjax.evaluation import overtaking_summary

    runs = [_run(171.1, 9168.3, 0.1, 2.43), _run(171.2, 9168.4, 0.11, 2.44)]
    row = _load("summarise")._fig45_row("agent2", overtaking_summary(runs, "B"))
    # the median, (171.1 + 171.2) / 2 = 171.14999999999998, gave 171.1 with round(x, 1)
    assert row == "| agent2 | B | 2/2 | 171.15 | 9168.35 | 0.105 | 2.435 |"


def test_fig45_difference_that_rounds_to_zero_prints_without_a_minus_sign(tmp_path, capsys):
    # median(0.45, 0.47) = 0.45999999999999996: minus agent1's 0.46 it is -5.6e-17, once "-0.000"
    for seed in ("s0", "s1"):
        for agent, cars in (("agent1", (0.46, 0.46)), ("agent2", (0.45, 0.47))):
            _write_eval(tmp_path / seed, agent, "A", [_run(100.0, 5000.0, c, 2.0) for c in cars])
    _load("summarise").fig45(tmp_path / "s0", tmp_path / "s1", resamples=20)
    row = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("| agent2 - agent1 | A | car contact"))
    assert row.startswith("| agent2 - agent1 | A | car contact (s) | +0.000, +0.000 | +0.000 [") and "-0.000" not in row


def test_fig45_paired_differences_carry_the_seed_spread_into_the_interval():
    diffs = _load("summarise").paired_differences
    same = lambda v, n=5: [_run(None, None, 0.0, v) for _ in range(n)]
    # Agent2 1 s more wall contact than Agent1 in both seeds: every resample differs by exactly 1.
    by_seed = {("agent1", "A"): [same(2.0), same(1.0)], ("agent2", "A"): [same(3.0), same(2.0)]}
    assert diffs(by_seed, "agent2", "agent1", "A", "wall_contact_s") == ([1.0, 1.0], 1.0, (1.0, 1.0))
    # +1 in one seed, -1 in the other: the pooled medians agree, the interval spans both seeds.
    by_seed[("agent2", "A")] = [same(3.0), same(0.0)]
    per, pooled, ci = diffs(by_seed, "agent2", "agent1", "A", "wall_contact_s")
    assert per == [1.0, -1.0] and ci == (-1.0, 1.0) and pooled == 0.0
    # Runs that vary within a seed, agent2's run i 1 s above agent1's run i: drawn in pairs (the
    # default), every resample differs by 1; drawn on their own, the interval widens.
    spread = lambda lo: [_run(None, None, 0.0, lo + i) for i in range(5)]
    by_seed = {("agent1", "A"): [spread(1.0), spread(1.0)], ("agent2", "A"): [spread(2.0), spread(2.0)]}
    assert diffs(by_seed, "agent2", "agent1", "A", "wall_contact_s") == ([1.0, 1.0], 1.0, (1.0, 1.0))
    per, pooled, ci = diffs(by_seed, "agent2", "agent1", "A", "wall_contact_s", paired=False)
    assert per == [1.0, 1.0] and pooled == 1.0 and ci[0] < 0.0 and ci[1] > 2.0
    # No finished run for one agent: no travel-time difference, not a crash.
    assert diffs(by_seed, "agent2", "agent1", "A", "travel_time_s") == ([None, None], None, None)


def test_fig45_paired_bootstrap_refuses_seeds_whose_agents_ran_different_numbers_of_runs():
    diffs = _load("summarise").paired_differences
    by_seed = {("agent1", "B"): [[_run(None, None, 0.0, 1.0)] * 3], ("agent2", "B"): [[_run(None, None, 0.0, 2.0)] * 2]}
    with pytest.raises(SystemExit, match="sweep 0 holds 2 and 3 runs"):
        diffs(by_seed, "agent2", "agent1", "B", "wall_contact_s")
    with pytest.raises(SystemExit, match="fig45_seed4 holds 2 and 3 runs"):
        diffs(by_seed, "agent2", "agent1", "B", "wall_contact_s", names=["fig45_seed4"])
    assert diffs(by_seed, "agent2", "agent1", "B", "wall_contact_s", paired=False)[:2] == ([1.0], 1.0)


def test_sign_flip_p_counts_the_sign_assignments_at_least_as_extreme_as_observed():
    p = _load("summarise").sign_flip_p
    assert p([1.0, 2.0, 3.0]) == 2 / 8  # only all-plus and all-minus reach |6|
    # |3 - 1 + 2| = 4: of the eight +-3 +-1 +-2 sums, 6, 4, -4 and -6 reach it.
    assert p([3.0, -1.0, 2.0]) == 4 / 8
    assert p([1.0, -1.0]) == 1.0
    assert p([0.5] * 6) == 2 / 64  # six seeds of one sign: the smallest p six seeds can give
    assert p([None, 1.0]) is None and p([None, 1.0, 2.0]) == 0.5  # seeds without a difference are left out


def test_unpaired_bootstrap_reproduces_the_published_six_seed_interval():
    """docs/results.md's Fig. 4/5 seed-5 table was made before the bootstrap was paired: --unpaired
    --resamples 2000 must still give its numbers from the committed raw data (with the pinned
    numpy, whose `Generator.integers` stream the draws follow)."""
    diffs = _load("summarise").paired_differences
    roots = [ROOT / "benchmarks" / "results" / f"fig45_2026-12-{d}_seed{s}" for d, s in
             (("18", 0), ("18", 1), ("18", 2), ("18", 3), ("22", 4), ("22", 5))]
    if not all(r.is_dir() for r in roots):
        pytest.skip("the Fig. 4/5 raw data is not in this checkout")
    runs = lambda agent: [json.loads((r / f"{agent}.B.json").read_text())["runs"] for r in roots]
    by_seed = {(a, "B"): runs(a) for a in ("agent2", "agent3")}
    per, pooled, ci = diffs(by_seed, "agent3", "agent2", "B", "travel_time_s", resamples=2000, paired=False)
    assert [round(x, 2) for x in per] == [10.85, 37.85, 37.2, 5.25, 70.25, 18.75]
    assert round(pooled, 2) == 25.0 and tuple(round(x, 2) for x in ci) == (2.24, 61.75)
    # ... and the default (paired, 10,000 resamples) the interval that docs/results.md quotes for it.
    per, pooled, ci = diffs(by_seed, "agent3", "agent2", "B", "travel_time_s")
    assert round(pooled, 2) == 25.0 and tuple(round(x, 2) for x in ci) == (1.95, 61.85)
    # The A row, which results.md's correction is about: +0.25 published, -0.50 with the default.
    by_seed = {(a, "A"): [json.loads((r / f"{a}.A.json").read_text())["runs"] for r in roots] for a in ("agent2", "agent3")}
    ci = diffs(by_seed, "agent3", "agent2", "A", "travel_time_s", resamples=2000, paired=False)[2]
    assert tuple(round(x, 2) for x in ci) == (0.25, 45.95)
    per, pooled, ci = diffs(by_seed, "agent3", "agent2", "A", "travel_time_s")
    assert round(pooled, 2) == 23.7 and tuple(round(x, 2) for x in ci) == (-0.5, 46.4)


def test_summarise_cli_names_an_unknown_table_or_a_missing_folder(tmp_path, capsys):
    main = _load("summarise").main
    for ask in (["--help"], ["fig45", "-h"]):
        main(ask)  # returns: exit status 0
        assert capsys.readouterr().out.startswith("usage: summarise.py table2 DIR | fig45 [--unpaired]")
    with pytest.raises(SystemExit, match="fig9: unknown table"):
        main(["fig9", str(tmp_path)])
    with pytest.raises(SystemExit, match="no_such: no such folder"):
        main(["fig45", str(tmp_path / "no_such")])
    with pytest.raises(SystemExit, match="fig45: --paired: unknown option"):
        main(["fig45", "--paired", str(tmp_path)])
    with pytest.raises(SystemExit, match="table2: --unpaired: unknown option"):
        main(["table2", "--unpaired", str(tmp_path)])
    with pytest.raises(SystemExit, match="table2: 2 folders given"):
        main(["table2", str(tmp_path), str(tmp_path)])
    with pytest.raises(SystemExit, match="fig45: 0 folders given"):
        main(["fig45", "--unpaired"])
    with pytest.raises(SystemExit, match="--resamples x: expected a whole number >= 1"):
        main(["fig45", "--resamples", "x", str(tmp_path)])
    with pytest.raises(SystemExit, match=r"--resamples \(missing\)"):
        main(["fig3", str(tmp_path), "--resamples"])


def test_summarise_cli_passes_its_bootstrap_options_to_the_bootstrap(tmp_path, capsys):
    head = "chunk,stage,transitions,reward,wall_frac,eval_lap_s\n"
    for seed in ("s0", "s1"):
        for agent, wall in (("curriculum", 2.0), ("standard", 3.0)):
            runs = [_run(100.0, 5000.0, 0.5, wall) for _ in range(3)]
            (tmp_path / seed / agent).mkdir(parents=True)
            (tmp_path / seed / agent / "metrics.csv").write_text(head + "1,a,500,1.0,0.1,90.0\n")
            _write_eval(tmp_path / seed, agent, "A", runs)
    s, dirs = _load("summarise"), [str(tmp_path / "s0"), str(tmp_path / "s1")]
    real, calls = s.paired_differences, []
    s.paired_differences = lambda *a, **kw: calls.append((a[5] if len(a) > 5 else kw.get("resamples"), kw["paired"])) or real(*a, **kw)
    for table in ("fig45", "fig3"):
        calls.clear()
        s.main([table, *dirs])
        assert calls == [(10_000, True)] * 3 and "pooled [95 % interval, paired, 10,000 resamples]" in capsys.readouterr().out
        calls.clear()
        s.main([table, "--unpaired", "--resamples", "50", *dirs])
        assert calls == [(50, False)] * 3 and "pooled [95 % interval, unpaired, 50 resamples]" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="fig3: --plot d.png: the differences need at least two sweep folders"):
        s.main(["fig3", "--plot", "d.png", dirs[0]])
    assert capsys.readouterr().out == ""  # refused before any table printed
    with pytest.raises(SystemExit, match="--resamples ²: expected a whole number"):
        s.main(["fig45", "--resamples", "²", *dirs])
    # --pairing: fig3 passes it on, table2 has none, one folder has no pooled pairs.
    s.main(["fig3", "--pairing", "--resamples", "5", *dirs])
    assert "| standard, curriculum | A | wall contact (s) | 6 | n/a |" in capsys.readouterr().out  # no spread
    with pytest.raises(SystemExit, match="table2: --pairing: unknown option"):
        s.main(["table2", "--pairing", dirs[0]])
    with pytest.raises(SystemExit, match="fig45: --pairing: the pooled pairs need at least two sweep folders"):
        s.main(["fig45", "--pairing", dirs[0]])
    # Two folders but no agent in both: nothing to correlate is refused, not an empty table.
    _write_eval(tmp_path / "t0", "agent1", "A", [_run(100.0, 1.0, 0.5, 1.0)] * 3)
    _write_eval(tmp_path / "t1", "agent2", "A", [_run(100.0, 1.0, 0.5, 1.0)] * 3)
    capsys.readouterr()
    for opt in (["--pairing"], ["--plot", str(tmp_path / "d.png")]):
        with pytest.raises(SystemExit, match="no agent and the one before it .* ran in two of the sweeps"):
            s.main(["fig45", *opt, "--resamples", "5", str(tmp_path / "t0"), str(tmp_path / "t1")])
        assert capsys.readouterr().out == ""  # refused before any table printed
        with pytest.raises(SystemExit, match="no agent and the one before it .* ran in two of the sweeps"):
            s.main(["fig3", *opt, "--resamples", "5", str(tmp_path / "t0"), str(tmp_path / "t1")])
        assert capsys.readouterr().out == ""  # fig3 too, before its own training table (it printed first until 2026-12-24)
    with pytest.raises(SystemExit, match="--plot -h: expected a FILE.png"):  # an option's value, not a call for help
        s.main(["fig45", "--plot", "-h", *dirs])


def test_summarise_plot_draws_each_pair_pooled_with_its_interval_and_the_seeds(tmp_path, capsys):
    for seed, shift in (("s0", 0.0), ("s1", 2.0)):
        for agent, wall in (("agent1", 2.0), ("agent2", 3.0)):
            runs = [_run(100.0 + (shift if agent == "agent2" else 0.0), 5000.0, 0.5, wall) for _ in range(3)]
            _write_eval(tmp_path / seed, agent, "B", runs)
    s, dirs, png = _load("summarise"), [tmp_path / "s0", tmp_path / "s1"], tmp_path / "out" / "diff.png"
    s.main(["fig45", "--resamples", "200", "--plot", str(png), *map(str, dirs)])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and str(png) in capsys.readouterr().out
    assert [p.name for p in png.parent.iterdir()] == ["diff.png"]  # no temporary file left
    captured = []
    s.plot_differences = lambda rows, out, what: captured.append((rows, what))
    s.fig45(*dirs, resamples=200, plot=png)
    rows, what = captured[0]
    travel = next(r for r in rows if r["metric"] == "travel time (s)")
    # agent2 is 0 s and 2 s slower in the two seeds: pooled median difference 1 s; a zero flips to
    # itself, so every sign assignment reaches |0 + 2| and p = 1
    assert travel["pair"] == "agent2 - agent1, B" and travel["per_seed"] == [0.0, 2.0] and travel["pooled"] == 1.0
    assert travel["ci"] == (0.0, 2.0) and travel["p"] == 1.0 and what == "2 sweeps, 95 % interval paired, 200 resamples"
    with pytest.raises(SystemExit, match="the differences need at least two sweep folders"):
        s.fig45(dirs[0], plot=png)
    with pytest.raises(SystemExit, match="--plot x.svg: expected a FILE.png"):
        s.main(["fig45", "--plot", "x.svg", *map(str, dirs)])


def test_summarise_plot_draws_an_interval_that_misses_the_pooled_value_and_none_where_there_is_none(tmp_path):
    s = _load("summarise")
    rows = [{"pair": "agent3 - agent2, B", "metric": name, "per_seed": [1.0, None, 3.0], "pooled": 5.0,
             "ci": (1.0, 4.0) if name == "travel time (s)" else None, "p": 0.5 if name == "travel time (s)" else None}
            for name, _ in s._METRICS]
    fig = s.plot_differences(rows, tmp_path / "f.png", "test")
    travel, car = fig.axes[0], fig.axes[1]
    # the bar spans the interval's own ends (1 to 4 s), left of the pooled diamond at 5 s
    assert [tuple(seg[:, 0]) for seg in travel.collections[0].get_segments()] == [(1.0, 4.0)]
    assert [tuple(l.get_xdata()) for l in travel.lines if l.get_marker() == "D"] == [(5.0,)]
    assert [tuple(l.get_xdata()) for l in travel.lines if l.get_marker() == "o"] == [(1.0, 3.0)]
    assert len(car.collections) == 0  # no interval, no bar
    assert [x.get_text() for x in travel.texts] == ["p=0.500"] and len(car.texts) == 0
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


def test_fig45_summary_of_several_seeds_prints_each_agent_against_the_one_before(tmp_path, capsys):
    for seed, shift in (("s0", 0.0), ("s1", 10.0)):
        for agent, extra in (("agent1", 0.0), ("agent2", 5.0)):
            _write_eval(tmp_path / seed, agent, "A", [_run(100.0 + shift + extra, 5000.0, 0.5, 2.0 + extra / 10) for _ in range(3)])
    _load("summarise").fig45(tmp_path / "s0", tmp_path / "s1")
    out = capsys.readouterr().out.splitlines()
    head = ("| difference | setting | metric | per sweep | pooled [95 % interval, paired, 10,000 resamples] | "
            "sign-flip p (mean per-sweep difference) |")
    rows = out[out.index(head) + 2:]
    assert rows == ["| agent2 - agent1 | A | travel time (s) | +5.00, +5.00 | +5.00 [+5.00, +5.00] | 0.500 |",
                    "| agent2 - agent1 | A | car contact (s) | +0.000, +0.000 | +0.000 [+0.000, +0.000] | 1.000 |",
                    "| agent2 - agent1 | A | wall contact (s) | +0.500, +0.500 | +0.500 [+0.500, +0.500] | 0.500 |"]
    # A third sweep without agent2 is left out of the pair, and the rows say which sweeps remain.
    (tmp_path / "s2").mkdir()
    (tmp_path / "s2" / "agent1.A.json").write_text((tmp_path / "s0" / "agent1.A.json").read_text())
    _load("summarise").fig45(tmp_path / "s0", tmp_path / "s1", tmp_path / "s2")
    out = capsys.readouterr().out.splitlines()
    assert "| agent2 - agent1 | A | travel time (s) | +5.00, +5.00 (s0, s1) | +5.00 [+5.00, +5.00] | 0.500 |" in out


def test_fig3_summary_splits_training_at_half_the_transitions_and_reads_both_folder_layouts(tmp_path, capsys):
    head = "chunk,stage,transitions,reward,wall_frac,eval_lap_s\n"
    # 4 chunks of 250 transitions: the first half ends at 500 (inclusive), the second holds 750 and 1000.
    rows = {"curriculum": ["1,stage1,250,1.0,0.5,90.0", "2,stage1,500,2.0,0.5,", "3,stage2,750,4.0,0.1,80.0",
                           "4,stage2,1000,5.0,0.2,nan"],
            "standard": ["1,overtaking,250,0.0,0.4,", "2,overtaking,500,1.0,0.4,88.0",
                         "3,overtaking,750,3.0,0.3,84.0", "4,overtaking,1000,4.0,0.3,82.0"]}
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "curriculum").mkdir()  # as the script writes it: <run>/metrics.csv
    (tmp_path / "runs" / "curriculum" / "metrics.csv").write_text(head + "\n".join(rows["curriculum"]) + "\n")
    (tmp_path / "runs" / "standard.metrics.csv").write_text(head + "\n".join(rows["standard"]) + "\n")  # as kept in benchmarks/results
    _write_eval(tmp_path / "runs", "curriculum", "A", [_run(100.0, 5000.0, 0.5, 2.0)])
    _load("summarise").fig3(tmp_path / "runs")
    out = capsys.readouterr().out.splitlines()
    assert out[2:4] == ["| runs | curriculum | 4.50 | 0.150 | 80.00 | 90.00 |",
                        "| runs | standard | 3.50 | 0.300 | 83.00 | 88.00 |"]
    assert "| curriculum | A | 1/1 | 100.0 | 5000.0 | 0.5 | 2.0 |" in out  # the A/B part is fig45's
    (tmp_path / "runs" / "standard.metrics.csv").unlink()
    with pytest.raises(SystemExit, match="has no standard/metrics.csv"):
        _load("summarise").fig3(tmp_path / "runs")


def test_fig3_summary_of_several_seeds_gives_the_standard_run_minus_the_curriculum(tmp_path, capsys):
    head = "chunk,stage,transitions,reward,wall_frac,eval_lap_s\n"
    for seed in ("s0", "s1"):
        for run, wall in (("curriculum", 2.0), ("standard", 3.0)):
            (tmp_path / seed / run).mkdir(parents=True)
            (tmp_path / seed / run / "metrics.csv").write_text(head + "1,a,500,1.0,0.1,90.0\n2,b,1000,2.0,0.1,80.0\n")
            _write_eval(tmp_path / seed, run, "A", [_run(100.0, 5000.0, 0.5, wall) for _ in range(3)])
    _load("summarise").fig3(tmp_path / "s0", tmp_path / "s1")
    out = capsys.readouterr().out.splitlines()
    assert "| standard - curriculum | A | wall contact (s) | +1.000, +1.000 | +1.000 [+1.000, +1.000] | 0.500 |" in out
    with pytest.raises(SystemExit, match="s0 given twice"):
        _load("summarise").fig3(tmp_path / "s0", tmp_path / "s1", tmp_path / "s0")
    (tmp_path / "s1" / "standard" / "metrics.csv").write_text(head + "1,a,500,1.0,0.1,90.0\n")  # stopped halfway
    with pytest.raises(SystemExit, match=r"s1: the runs end at different transitions \(curriculum 1,000, standard 500\)"):
        _load("summarise").fig3(tmp_path / "s0", tmp_path / "s1")
    (tmp_path / "s1" / "standard" / "metrics.csv").write_text(head)  # a run that logged no chunk
    with pytest.raises(SystemExit, match="has no chunk"):
        _load("summarise").fig3(tmp_path / "s0", tmp_path / "s1")
    (tmp_path / "s1" / "standard" / "metrics.csv").write_text("chunk,transitions\n1,500\n")
    with pytest.raises(SystemExit, match=r"standard/metrics.csv: not a `gtsjax train` metrics.csv \(KeyError"):
        _load("summarise").fig3(tmp_path / "s0", tmp_path / "s1")


def test_pairing_correlation_centres_each_sweep_and_skips_runs_without_a_value():
    corr = _load("summarise").pairing_correlation
    walls = lambda vs: [_run(None, None, 0.0, v) for v in vs]
    # Agent b's run i tracks agent a's within each sweep, while across the sweeps a rises by 10 s
    # and b falls by 5 s: without centring the pooled r would be about -0.89.
    ra, rb = [walls([1.0, 2.0, 3.0]), walls([11.0, 13.0, 12.0])], [walls([5.0, 6.0, 7.0]), walls([0.0, 2.0, 1.0])]
    r, n = corr(ra, rb, "wall_contact_s")
    assert n == 6 and r == pytest.approx(1.0)
    r, n = corr(ra, [list(reversed(x)) for x in rb], "wall_contact_s")
    # centred products: sweep 0 -1 + 0 - 1, sweep 1 0 + 1 + 0; each agent's squares sum to 2 + 2
    assert r == pytest.approx((-2 + 1) / 4)
    # Travel time counts only run pairs where both passed all five; under 3 pairs, no correlation.
    ta = [[_run(100.0, 1, 0, 0), _run(None, None, 0, 0), _run(104.0, 1, 0, 0), _run(102.0, 1, 0, 0)]]
    tb = [[_run(90.0, 1, 0, 0), _run(95.0, 1, 0, 0), _run(None, None, 0, 0), _run(93.0, 1, 0, 0)]]
    r, n = corr(ta, tb, "travel_time_s")
    assert (r, n) == (None, 2)
    assert corr([walls([1.0, 1.0, 1.0])], [walls([1.0, 2.0, 3.0])], "wall_contact_s") == (None, 3)  # no spread
    assert corr([walls([0.1, 0.1, 0.1])], [walls([1.0, 2.0, 3.0])], "wall_contact_s") == (None, 3)  # nor to rounding
    # A sweep with a single counted pair adds nothing (nothing varies within it).
    lone = [[_run(100.0, 1, 0, 0), _run(None, None, 0, 0)]], [[_run(90.0, 1, 0, 0), _run(95.0, 1, 0, 0)]]
    assert corr(ta + lone[0], tb + lone[1], "travel_time_s") == (None, 2)
    with pytest.raises(SystemExit, match="agent3 and agent2 in B: fig45_seed3 holds 3 and 2 runs"):
        corr([walls([1.0, 2.0, 3.0])], [walls([1.0, 2.0])], "wall_contact_s", ["fig45_seed3"], "agent3 and agent2 in B")


def test_pairing_table_reproduces_the_six_seed_correlations_docs_quote(capsys):
    """docs/results.md ("Pooled intervals"): Agent2's and Agent3's run-i values, centred per seed,
    correlate at -0.14 to +0.02 over the six seeds (48-60 pairs), Agent1's and Agent2's at -0.10
    to +0.08 but -0.34 for car contact in B."""
    roots = [ROOT / "benchmarks" / "results" / f"fig45_2026-12-{d}_seed{s}" for d, s in
             (("18", 0), ("18", 1), ("18", 2), ("18", 3), ("22", 4), ("22", 5))]
    if not all(r.is_dir() for r in roots):
        pytest.skip("the Fig. 4/5 raw data is not in this checkout")
    _load("summarise").main(["fig45", "--pairing", "--resamples", "10", *map(str, roots)])
    out = capsys.readouterr().out.splitlines()
    got = lambda pair: {tuple(c.strip() for c in x.split("|")[2:4]): (int(x.split("|")[4]), float(x.split("|")[5]))
                        for x in out if x.startswith(f"| {pair} |")}
    assert got("agent3, agent2") == {("A", "travel time (s)"): (58, 0.02), ("A", "car contact (s)"): (60, -0.01),
                                     ("A", "wall contact (s)"): (60, -0.10), ("B", "travel time (s)"): (48, -0.02),
                                     ("B", "car contact (s)"): (60, -0.14), ("B", "wall contact (s)"): (60, -0.07)}
    agent21 = got("agent2, agent1")
    assert agent21.pop(("B", "car contact (s)")) == (60, -0.34)
    assert len(agent21) == 5 and all(-0.10 <= r <= 0.08 for _, r in agent21.values())
    assert {r for _, r in agent21.values()} >= {-0.10, 0.08}  # the range's two ends


def test_pairing_table_prints_a_correlation_that_rounds_to_zero_without_a_minus_sign(tmp_path, capsys):
    # run-i wall contact of agent2 against agent1's 1-4 s: r = -0.0034, once printed "-0.00"
    for seed in ("s0", "s1"):
        _write_eval(tmp_path / seed, "agent1", "A", [_run(100.0, 1.0, 0.5, w) for w in (1.0, 2.0, 3.0, 4.0)])
        _write_eval(tmp_path / seed, "agent2", "A", [_run(100.0, 1.0, 0.5, w) for w in (1.0, -1.0, -1.0, 0.99)])
    _load("summarise").main(["fig45", "--pairing", "--resamples", "5", str(tmp_path / "s0"), str(tmp_path / "s1")])
    assert "| agent2, agent1 | A | wall contact (s) | 8 | +0.00 |" in capsys.readouterr().out


def test_average_snapshots_script_averages_the_last_k_or_prints_nothing_without_snapshots(tmp_path):
    # Under `set -e` an empty or missing snapshots/ once stopped benchmarks/learning.sh after one seed.
    import os
    import stat
    import subprocess

    script = ROOT / "experiments" / "lib" / "average_snapshots.sh"
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "gtsjax"  # records its arguments instead of averaging and evaluating
    fake.write_text('#!/usr/bin/env bash\necho "$*" >> "$CALLS"\n[ "$1" = eval ] && echo "{\\"ok\\": 1}" || true\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "CALLS": str(tmp_path / "calls")}
    run = tmp_path / "run"
    run.mkdir()
    res = subprocess.run(["bash", str(script), str(run), "10"], capture_output=True, text=True, env=env)
    assert res.returncode == 0 and res.stdout == "" and not (tmp_path / "calls").exists()
    (run / "snapshots").mkdir()
    for i in (1, 2, 3):
        (run / "snapshots" / f"policy_{i:010d}.safetensors").write_bytes(b"")
    (run / "policy_avg.safetensors").write_bytes(b"old")
    res = subprocess.run(["bash", str(script), str(run), "2"], capture_output=True, text=True, env=env)
    assert res.returncode == 0 and json.loads(res.stdout) == {"ok": 1}
    calls = (tmp_path / "calls").read_text().splitlines()
    assert calls == [f"average {run} --last 2 --out {run}/policy_avg.safetensors",
                     f"eval {run}/policy_avg.safetensors --json"]
    assert not (run / "policy_avg.safetensors").exists()  # the old average removed, not reused
    (tmp_path / "calls").unlink()
    subprocess.run(["bash", str(script), str(run), "10"], check=True, capture_output=True, env=env)
    assert (tmp_path / "calls").read_text().splitlines()[0].startswith(f"average {run} --last 3 ")


def test_learning_benchmark_passes_stop_at_and_its_other_settings_to_each_seeds_training(tmp_path):
    # STOP_AT retrains a run to the same bits whatever the machine's load (given minutes enough).
    import os
    import re
    import shutil
    import subprocess

    read = set(re.findall(r"\$\{([A-Z_]+)[:}]", (ROOT / "benchmarks" / "learning.sh").read_text()))
    assert {"STOP_AT", "N_STEP", "SNAPSHOTS", "C_W"} <= read  # the settings it reads, none inherited below

    for rel in ("benchmarks/learning.sh", "experiments/lib/average_snapshots.sh"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "gtsjax").write_text('#!/usr/bin/env bash\necho "$*" >> "$CALLS"\n[ "$1" = eval ] && echo "{}" || true\n')
    (bin_dir / "gtsjax").chmod(0o755)
    (tmp_path / "experiments" / "venv.sh").write_text(f'export PATH="{bin_dir}:$PATH"\n')
    (tmp_path / "benchmarks" / "summarise_learning.py").write_text("")

    def trains(**env):
        calls = tmp_path / "calls"
        calls.unlink(missing_ok=True)
        res = subprocess.run(["bash", "benchmarks/learning.sh", "7", "3", "5"], cwd=tmp_path, capture_output=True,
                             text=True, env={**{k: v for k, v in os.environ.items() if k not in read},
                                             "CALLS": str(calls), "OVERWRITE": "1", "OUT": "runs/x", **env})
        assert res.returncode == 0, res.stderr
        return [c for c in calls.read_text().splitlines() if c.startswith("train")]

    got = trains(STOP_AT="1732000", N_STEP="3", SNAPSHOTS="1", SEQUENTIAL="1")
    assert [c.split("--seed ")[1].split()[0] for c in got] == ["3", "5"]
    assert all("--stop-at 1732000" in c and "--n-step 3" in c and "--keep-snapshots" in c and "--minutes 7" in c
               for c in got), got
    assert not any("--stop-at" in c or "--keep-snapshots" in c for c in trains()), "unset: the preset's own"
