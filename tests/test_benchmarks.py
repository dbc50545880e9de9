"""benchmark/update_speed.py's before/after and --floor modes run and refuse bad input with one line (no timing is asserted:
a performance claim comes from the benchmark's printed numbers, not from a test)."""

import os
import re
import shutil
import subprocess
import sys
from types import SimpleNamespace
from unittest import mock

import pytest
from helpers import ROOT

UPDATE_SPEED = os.path.join(ROOT, "benchmark", "update_speed.py")


def update_speed(*argv):
    return subprocess.run([sys.executable, UPDATE_SPEED, *argv], capture_output=True, text=True, timeout=300)


def update_speed_module():
    sys.path.insert(0, os.path.dirname(UPDATE_SPEED))
    import update_speed

    return update_speed


def test_before_after_times_the_changed_scripts_and_refuses_bad_input(tmp_path):
    for script in ("maddpg.py", "mh_maddpg.py"):
        shutil.copy(os.path.join(ROOT, script), tmp_path / script)
    with open(tmp_path / "mh_maddpg.py", "a") as f:
        f.write("\n# changed\n")
    result = update_speed("--before", str(tmp_path), "--repeats", "2", "--rounds", "1", "--threads", "1")
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.startswith("| mh_maddpg.py |")]
    assert [row.split(" | ")[1] for row in rows] == ["3", "4", "8"] and "| maddpg.py |" not in result.stdout
    named = update_speed("--before", str(tmp_path), "--scripts", "maddpg", "--repeats", "2", "--rounds", "1", "--clock", "cpu")
    assert named.returncode == 0 and named.stdout.count("| maddpg.py |") == 3, named.stderr
    for argv, message in [
        (["--before", str(tmp_path / "nope")], "not a folder"),
        (["--before", str(tmp_path), "--scripts", "matd3"], "--scripts matd3: not a script in both checkouts"),
    ]:
        bad = update_speed(*argv)
        assert bad.returncode != 0 and bad.stderr.count("\n") == 1 and message in bad.stderr, bad.stderr
    (tmp_path / "mh_maddpg.py").write_text(open(os.path.join(ROOT, "mh_maddpg.py")).read())
    same = update_speed("--before", str(tmp_path))
    assert same.returncode != 0 and "no script differs" in same.stderr


def test_floor_prints_one_line_per_script_and_setting_and_refuses_bad_input():
    result = update_speed("--floor", "--agents", "2", "3", "--batch", "8", "--repeats", "1", "--rounds", "1", "--threads", "1",
                          "--clock", "cpu", "--scripts", "maddpg", "matd3.py")  # fmt: skip
    assert result.returncode == 0, result.stderr
    keys = "update_ms floor_ms ratio adam_ms soft_ms rest_ms products gflop floor_gflops minflt".split()
    pattern = r"(\w+) n=(\d+) batch=(\d+) " + " ".join(rf"{key}=([\d.]+)" for key in keys)
    rows = [re.fullmatch(pattern, line) for line in result.stdout.splitlines() if not line.startswith(("#", "torch"))]
    assert all(rows) and [row.group(1, 2, 3) for row in rows] == [
        (script, n, "8") for n in ("2", "3") for script in ("maddpg", "matd3")
    ], result.stdout
    assert {row.group(1): row.group(3 + keys.index("products") + 1) for row in rows} == {"maddpg": "32", "matd3": "38.5"}
    module = update_speed_module()  # the refusals in-process: the one-line exit is the --before mode's, tested above
    for argv, message in [
        ({"agents": [1]}, "--agents must be at least 2"),
        ({"agents": [4], "batch": [3]}, "--batch at least the largest --agents"),
        ({"scripts": ["nope"]}, "--scripts nope: not a script"),
    ]:
        cli = SimpleNamespace(**{"agents": [4], "batch": [256], "scripts": None, **argv})
        with pytest.raises(SystemExit, match=re.escape(message)):
            module.floor_table(cli, module.update_args())


FLOOR = ["--floor", "--agents", "2", "--batch", "8", "--scripts", "maddpg", "--threads", "1"]  # quick, were a flag let through


@pytest.mark.parametrize(
    "argv, message",
    [
        (FLOOR + ["--repeats", "0"], "--repeats must be >= 1, got 0"),
        (FLOOR + ["--repeats", "-1"], "--repeats must be >= 1, got -1"),
        (FLOOR + ["--threads", "0"], "--threads must be >= 1, got 0"),
        (FLOOR + ["--threads", "-1"], "--threads must be >= 1, got -1"),
        (FLOOR + ["--threads", "100000"], f"--threads must be at most this machine's {os.cpu_count()} CPUs, got 100000"),
        (FLOOR + ["--rounds", "0"], "--rounds must be >= 1, got 0"),
        (FLOOR + ["--rounds", "-1"], "--rounds must be >= 1, got -1"),
        (["--scripts", "maddpg", "--repeats", "1", "--rounds", "1"], "--scripts goes with --before or --floor"),
        (["--products", "--repeats", "1", "--rounds", "1"], "--products goes with --floor"),
        (["--agents", "2", "--repeats", "1", "--rounds", "1"], "--agents goes with --floor"),
        (["--batch", "8", "--repeats", "1", "--rounds", "1"], "--batch goes with --floor"),
        (FLOOR + ["--before", "."], "--before and --floor are two modes: choose one"),
    ],
)
def test_bad_flags_are_refused_in_one_line_before_any_timing(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        update_speed_module().main(argv)
    out, err = capsys.readouterr()
    assert exit_.value.code == 2 and out == "" and err.splitlines()[-1] == f"update_speed.py: error: {message}", err


def test_step_share_prints_every_part_of_a_vector_step_and_totals_that_add_up(capsys):
    step_share = os.path.join(ROOT, "benchmark", "step_share.py")
    argv = ["--env-id", "mpe2.simple_spread_v3", "flocking_v0", "--scripts", "maddpg", "matd3.py", "--num-envs", "2"]
    argv += ["--updates-per-step", "1", "3", "--seconds", "0.01", "--repeats", "1", "--buffer-size", "300"]
    result = subprocess.run([sys.executable, step_share, *argv], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    number, head = r"([\d.]+)", r"(\S+) script=(\w+\.py) num_envs=2 part="
    part_line = re.compile(head + r"(\w+) " + " ".join(f"{key}={number}" for key in ("ms", "share", "alone_ms")))
    keys = "ms sps env_share update_share alone_ms alone_sps".split()
    total_line = re.compile(head + r"total updates_per_step=(\d+) " + " ".join(f"{key}={number}" for key in keys))
    parts = [m.groups() for m in map(part_line.fullmatch, result.stdout.splitlines()) if m]
    totals = [m.groups() for m in map(total_line.fullmatch, result.stdout.splitlines()) if m]
    rows = [(env, script) for env in ("mpe2.simple_spread_v3", "flocking_v0") for script in ("maddpg.py", "matd3.py")]
    names = ["env_step", "act", "rb_add", "rb_sample", "update"]
    assert [p[:3] for p in parts] == [row + (name,) for row in rows for name in names], result.stdout
    assert [t[:3] for t in totals] == [row + (k,) for row in rows for k in ("1", "3")], result.stdout
    assert len(parts) + len(totals) + 1 == len(result.stdout.splitlines()) and result.stdout.startswith("# torch")
    for i, row in enumerate(rows):
        ms = {p[2]: float(p[3]) for p in parts[5 * i : 5 * i + 5]}
        alone = {p[2]: float(p[5]) for p in parts[5 * i : 5 * i + 5]}
        assert abs(sum(float(p[4]) for p in parts[5 * i : 5 * i + 5]) - 1) < 1e-3, row
        assert min(ms.values()) > 0 and min(alone.values()) > 0, row
        for k, total, sps, env_share, update_share, alone_total, alone_sps in (
            (int(t[2]), *map(float, t[3:])) for t in totals[2 * i : 2 * i + 2]
        ):
            for times, printed, rate in ((ms, total, sps), (alone, alone_total, alone_sps)):
                expected = times["env_step"] + times["act"] + times["rb_add"] + k * (times["rb_sample"] + times["update"])
                assert printed == pytest.approx(expected, rel=1e-3, abs=1e-3), row
                assert rate == pytest.approx(2000 / printed, abs=1), row
            assert env_share == pytest.approx(ms["env_step"] / total, abs=1e-3), row
            assert update_share == pytest.approx(k * (ms["rb_sample"] + ms["update"]) / total, abs=1e-3), row
    sys.path.insert(0, os.path.dirname(step_share))
    with mock.patch.dict(os.environ):  # its import sets OMP_NUM_THREADS for its own runs, not for the tests after this
        import step_share as module

    for bad, message in [
        (["--scripts", "nope"], "--scripts nope: not a script"),
        (["--env-id", "nope"], "--env-id nope: unknown env id"),
        (["--updates-per-step", "0"], "--updates-per-step must be >= 1, got 0"),
        (["--buffer-size", "10"], "--buffer-size must be >= the batch size (256), got 10"),
    ]:
        with pytest.raises(SystemExit):
            module.main(bad + ["--seconds", "0.01"])
        assert message in capsys.readouterr().err.splitlines()[-1]
