"""The blocks that the algorithm scripts share on purpose are the same text in every script that has them, so that
`diff maddpg.py <variant>.py` shows only what the variant adds. Scripts are discovered, not listed: a new script is
checked as soon as it exists."""

import ast
from collections import defaultdict

import pytest
from helpers import ROOT, SCRIPTS

# every script has these, word for word
CORE = ["make_env", "StackedLinear", "QNetwork", "Actor", "joint", "joint_with_own", "ReplayBufferSamples"]
CORE += ["ReplayBuffer", "evaluate", "clip_grad_norm_per_agent"]
# what a variant may change: its knobs, their checks (make_env checks the env it needs) and the update itself
VARIANT = {"Args", "check_args", "make_env", "update"}


def top_level_blocks(script):
    """Name -> source text of every top-level function and class of a script."""
    source = (ROOT / script).read_text()
    lines = source.splitlines()
    return {
        node.name: "\n".join(lines[node.lineno - 1 : node.end_lineno])  # whole lines: trailing comments count too
        for node in ast.parse(source).body
        if isinstance(node, (ast.FunctionDef, ast.ClassDef))
    }


BLOCKS = {script: top_level_blocks(script) for script in SCRIPTS}


def test_scripts_are_discovered():
    assert {"maddpg.py", "mh_maddpg.py", "matd3.py", "mh_matd3.py"} <= set(SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_script_has_the_core_blocks(script):
    missing = [name for name in CORE if name not in BLOCKS[script]]
    assert not missing, f"{script} lacks {missing}"


def shared_names():
    seen = defaultdict(list)
    for script, blocks in BLOCKS.items():
        for name in blocks:
            seen[name].append(script)
    return sorted(name for name, scripts in seen.items() if len(scripts) > 1 and name not in VARIANT)


@pytest.mark.parametrize("name", shared_names())
def test_shared_blocks_are_identical(name):
    """A block defined in several scripts (make_env, the networks, the buffer, evaluate, the MH helpers, ...) is the
    same text in all of them; the failure names the block and which scripts hold which version."""
    versions = defaultdict(list)
    for script, blocks in BLOCKS.items():
        if name in blocks:
            versions[blocks[name]].append(script)
    if len(versions) > 1:
        groups = sorted(versions.values(), key=len, reverse=True)
        pytest.fail(f"{name} has drifted: {' | '.join(', '.join(g) for g in groups)}")
