"""benchmark/update_speed.py's before/after mode runs and refuses bad input with one line (no timing is asserted:
a performance claim comes from the benchmark's printed numbers, not from a test)."""

import os
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
UPDATE_SPEED = os.path.join(ROOT, "benchmark", "update_speed.py")


def update_speed(*argv):
    return subprocess.run([sys.executable, UPDATE_SPEED, *argv], capture_output=True, text=True, timeout=300)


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
