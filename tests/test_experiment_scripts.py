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


def test_venv_setup_installs_the_spec_it_is_given_not_the_calling_scripts_arguments(tmp_path):
    # A sourced file without arguments would see the caller's "$1" (fig3_curriculum.sh 1000000 ...).
    import os
    import subprocess

    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    (bin_dir / "python").write_text("#!/bin/sh\n")
    (bin_dir / "python").chmod(0o755)
    (bin_dir / "activate").write_text('python() { echo "python $*" >> "$LOG"; }\n')
    log = tmp_path / "log"
    script = 'set -euo pipefail; set -- 1000000 cpu; . "$VENV_SH" ".[test]"; echo "$1 $2"'
    out = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={**os.environ, "LOG": str(log), "VENV_SH": str(ROOT / "experiments" / "venv.sh")})
    assert out.stdout.strip() == "1000000 cpu"  # the caller's arguments are left as they were
    assert log.read_text().splitlines() == ["python -m pip install -q --upgrade pip",
                                            "python -m pip install -q -c constraints.txt -e .[test]"]


def test_every_run_script_sets_up_the_venv_itself():
    # The paper's sweeps must run on a fresh checkout like the README's two commands.
    import re

    scripts = sorted([*ROOT.glob("experiments/*.sh"), *ROOT.glob("benchmarks/*.sh"), ROOT / "tests" / "run.sh"])
    scripts = [p for p in scripts if p.name != "venv.sh"]
    assert len(scripts) >= 7
    for p in scripts:
        text = p.read_text()
        assert re.search(r"^\. experiments/venv\.sh \S+$", text, re.M), f"{p.relative_to(ROOT)} does not source venv.sh with a spec"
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
