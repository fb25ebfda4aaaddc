"""The knowledge boundary (DESIGN 4a): the on-board software never sees the plant's truth.

Three ways it could leak, each checked: an on-board module importing the plant (directly or
through anything it imports, at module level or inside a function), an on-board node
started with a truth parameter, and a run handing the truth file to an on-board node.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from aist_selfdiag.runtime.knowledge import ONBOARD_NODES, PLANT_NODES, is_truth_key

PKG = Path(__file__).resolve().parent.parent / 'aist_selfdiag'


def module_file(name: str) -> Path | None:
    """The source file of an aist_selfdiag module (None outside the package)."""
    if not (name == 'aist_selfdiag' or name.startswith('aist_selfdiag.')):
        return None
    rel = Path(*name.split('.')[1:])
    for cand in (PKG / rel.with_suffix('.py'), PKG / rel / '__init__.py'):
        if cand.exists():
            return cand
    return None


def imported(path: Path, name: str) -> set[str]:
    """Every aist_selfdiag module a file imports, anywhere in it (lazy imports too)."""
    out: set[str] = set()
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                parts = package.split('.')
                base = '.'.join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            out.add(base)
            out.update(f'{base}.{a.name}' for a in node.names)  # from pkg import module
    return {m for m in out if module_file(m) is not None}


def closure(roots: list[str]) -> dict[str, str]:
    """module -> the module that first imported it, over everything reachable from roots."""
    seen: dict[str, str] = {r: '' for r in roots}
    todo = list(roots)
    while todo:
        name = todo.pop()
        path = module_file(name)
        parts = name.split('.')
        parents = ['.'.join(parts[:i]) for i in range(2, len(parts))]  # packages run first
        for dep in imported(path, name) | set(parents):
            if dep not in seen:
                seen[dep] = name
                todo.append(dep)
    return seen


def onboard_modules() -> list[str]:
    return sorted('aist_selfdiag.' + '.'.join(p.relative_to(PKG).with_suffix('').parts)
                  .replace('.__init__', '') for p in (PKG / 'onboard').rglob('*.py'))


@pytest.mark.parametrize('root', onboard_modules() + [f'aist_selfdiag.nodes.{n}'
                                                      for n in ONBOARD_NODES])
def test_onboard_code_imports_nothing_of_the_plant(root):
    reach = closure([root])
    leaks = sorted(m for m in reach if m == 'aist_selfdiag.plant'
                   or m.startswith('aist_selfdiag.plant.'))
    chain = []
    if leaks:
        m = leaks[0]
        while m:
            chain.append(m)
            m = reach[m]
    assert not leaks, f'{root} reaches the plant: ' + ' <- '.join(chain)


def test_the_import_check_finds_a_plant_import(tmp_path, monkeypatch):
    # The check above must be able to fail: a plant node does reach the plant.
    reach = closure(['aist_selfdiag.nodes.fog'])
    assert 'aist_selfdiag.plant.fog' in reach


def test_common_code_imports_neither_side():
    for path in sorted((PKG / 'common').rglob('*.py')):
        name = 'aist_selfdiag.common.' + path.stem
        for dep in closure([name]):
            assert not dep.startswith(('aist_selfdiag.plant', 'aist_selfdiag.onboard')), \
                f'{name} reaches {dep}'


def _start_node(node: str, params_file: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(90 + ONBOARD_NODES.index(node)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.Popen(
        [sys.executable, '-m', f'aist_selfdiag.nodes.{node}', '--ros-args',
         '--params-file', str(params_file), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.fixture(scope='module')
def nominal_file(tmp_path_factory) -> Path:
    """The defaults without the plant's names, as the orchestrator writes them."""
    from aist_selfdiag.runtime.config import default_params_path, load_params, write_params_file
    from aist_selfdiag.runtime.knowledge import nominal_params

    path = tmp_path_factory.mktemp('nominal') / 'params.yaml'
    write_params_file({**nominal_params(load_params()), 'use_sim_time': True}, path)
    assert default_params_path().exists()
    return path


@pytest.mark.parametrize('node', ONBOARD_NODES)
def test_onboard_node_refuses_a_truth_parameter(node, nominal_file):
    proc = _start_node(node, nominal_file,
                       '-p', 'truth.fog.scale_factor_error:=[0.001, 0.002, 0.003]')
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'truth parameter truth.fog.scale_factor_error' in lines[0], err


def test_onboard_node_starts_on_the_nominal_parameters(nominal_file):
    proc = _start_node('calibrator', nominal_file)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            proc.communicate(timeout=8)  # waits for its peers: it did not refuse to start
    finally:
        proc.terminate()
        proc.communicate(timeout=20)


def test_a_run_gives_the_truth_to_the_plant_nodes_only(quick_seed7):
    out = quick_seed7.out
    nominal = yaml.safe_load((out / 'params.yaml').read_text())
    assert list(nominal) == ['/**']
    leaked = [k for k in nominal['/**']['ros__parameters'] if is_truth_key(k)]
    assert leaked == []
    truth = yaml.safe_load((out / 'truth.yaml').read_text())
    assert sorted(s.strip('/') for s in truth) == sorted(PLANT_NODES)
    for section in truth.values():
        assert section['ros__parameters'] and all(
            is_truth_key(k) for k in section['ros__parameters'])
    procs = quick_seed7.report['processes']
    for n in ONBOARD_NODES:
        assert procs[n]['params_files'] == ['params.yaml'], n
    for n in PLANT_NODES:
        assert procs[n]['params_files'] == ['params.yaml', 'truth.yaml'], n
