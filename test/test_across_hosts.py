"""The graph across hosts, with network namespaces as the hosts (root needed, else skipped).

Host a runs run_all.py (plant, FOG, star tracker, controller, recorder) with
--external calibrator,noise_estimator; host b runs those two from the run's params.yaml
with the installed entry points. Over the shipped peers profile the bag equals the one-host
bag of the same seed, byte for byte per topic; a link taken down mid-run ends the run with
exit 1 within the lockstep deadline, naming the lost nodes, the bag readable. Over the TLS
profile a host c with a certificate of another CA neither receives the graph's topics nor
gets a message into the bag.

Marked ``netns``. The run across hosts whose bag is compared is conftest's
quick_seed7_again, which the determinism test uses too (one run for both).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import netns
import pytest
from rosbags.highlevel import AnyReader
from test_determinism import assert_same_files, bag_messages

from aist_selfdiag.bag.types import typestore
from aist_selfdiag.runtime.config import load_params, num
from aist_selfdiag.runtime.external import dds_dir

ROOT = netns.ROOT
PY = netns.PY
EXTERNAL = netns.EXTERNAL
clean_env, log_tail = netns.clean_env, netns.log_tail

pytestmark = [pytest.mark.netns,
              pytest.mark.skipif(bool(netns.available()), reason=netns.available() or 'ok')]


@pytest.fixture
def lab(tmp_path):
    lab = netns.Lab(tmp_path)
    try:
        yield lab
    finally:
        lab.close()


def test_graph_across_two_hosts_records_the_one_host_bag(quick_seed7, quick_seed7_again):
    """quick_seed7_again ran across hosts a and b (conftest: the same run serves the
    determinism test)."""
    assert quick_seed7.proc.returncode == 0, quick_seed7.proc.stderr
    again = quick_seed7_again
    assert again.split and again.proc.returncode == 0, again.proc.stderr[-2000:]
    assert all(again.report['processes'][n] == {'external': True} for n in EXTERNAL)
    one_host = bag_messages(quick_seed7.bag)
    split = bag_messages(again.bag)
    assert set(split) == set(one_host)
    for topic in one_host:
        assert len(split[topic]) == len(one_host[topic]), topic
        assert split[topic] == one_host[topic], topic
    assert_same_files(quick_seed7.bag, again.bag)  # the files too (canonical order)


def test_link_down_ends_the_run_naming_the_lost_nodes(quick_seed7, lab, tmp_path):
    assert quick_seed7.proc.returncode == 0, quick_seed7.proc.stderr
    deadline_s = num(load_params(), 'sim.lockstep_deadline_s')
    env_a, env_b = lab.peers_envs()
    out = tmp_path / 'cut'
    run, _ = lab.split_run(out, ['--scenario', 'quick', '--seed', '7',
                                 '--dds-profile', 'peers'], env_a, env_b)
    # Mid-run: the recorder has written 1 MB (the whole bag is about 20 MB).
    mcap = out / 'bag' / 'bag.mcap'
    while not (mcap.exists() and mcap.stat().st_size > 1_000_000):
        assert run.poll() is None, log_tail(tmp_path / 'run_all.log')
        time.sleep(0.1)
    t_cut = time.monotonic()
    lab.net.cut('b')
    code = run.wait(deadline_s + 60.0)
    ended_after = time.monotonic() - t_cut
    last = log_tail(tmp_path / 'run_all.log', 1)
    assert code == 1, log_tail(tmp_path / 'run_all.log')
    assert 'calibrator, noise_estimator lost' in last, last
    assert ended_after < deadline_s, ended_after  # the run's own deadline, not a speed
    # Readable, and each topic the one-host bag's first messages.
    one_host = bag_messages(quick_seed7.bag)
    cut = bag_messages(out / 'bag')
    assert 0 < len(cut['/fog/imu']) < len(one_host['/fog/imu'])
    assert cut['/fog/imu_calibrated'], 'nothing from host b before the cut'
    for topic, msgs in cut.items():
        assert msgs == one_host[topic][:len(msgs)], topic


# --- TLS -----------------------------------------------------------------------------------
HOLD = """name: hold
description: the initial attitude held (a short run for the TLS test)
duration_s: 60.0
phases:
  - {name: hold, start_s: 0.0, end_s: 60.0}
"""


def make_certs(out: Path, *args: str) -> None:
    proc = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'make_certs.py'),
                           '--out', str(out), *args], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_tls_graph_a_stranger_with_another_ca_neither_receives_nor_injects(lab, tmp_path):
    certs, other = tmp_path / 'certs', tmp_path / 'other_ca'
    make_certs(certs, 'a', 'b')
    make_certs(other, '--ca-name', 'another CA', 'c')
    a, b, c = (lab.net.add_host(n) for n in 'abc')
    tls = dds_dir() / 'tls.xml'
    # The stranger does not check the graph's certificates at all (verify_mode NONE, no
    # OpenSSL settings): whether it gets in is up to the graph's side alone.
    lax = tmp_path / 'lax.xml'
    lax.write_text(tls.read_text().replace('VERIFY_PEER', 'VERIFY_NONE'))
    assert lax.read_text() != tls.read_text()
    no_ssl_conf = tmp_path / 'empty_openssl.cnf'
    no_ssl_conf.write_text('# nothing\n')
    joined = dict(AIST_DDS_SERVER=a.address, ROS_AUTOMATIC_DISCOVERY_RANGE='SYSTEM_DEFAULT',
                  FASTRTPS_DEFAULT_PROFILES_FILE=str(tls))
    env_a = clean_env(AIST_DDS_SERVER=a.address, AIST_DDS_CERTS=str(certs / 'a'))
    env_b = clean_env(**joined, AIST_DDS_CERTS=str(certs / 'b'))
    scenario = tmp_path / 'hold.yaml'
    scenario.write_text(HOLD)
    out = tmp_path / 'tls'
    run, dom = lab.split_run(out, ['--scenario', str(scenario), '--seed', '3',
                                   '--dds-profile', 'tls'], env_a, env_b)
    # Probes: on a and b with their hosts' certificates (they must hear the graph and each
    # other), on c with the other CA's, publishing /diagnostics too.
    probe_env = {
        'a': clean_env(**joined, AIST_DDS_CERTS=str(certs / 'a'),
                       OPENSSL_CONF=str(dds_dir() / 'tls_openssl.cnf')),
        'b': clean_env(**joined, AIST_DDS_CERTS=str(certs / 'b'),
                       OPENSSL_CONF=str(dds_dir() / 'tls_openssl.cnf')),
        'c': clean_env(**{**joined, 'FASTRTPS_DEFAULT_PROFILES_FILE': str(lax)},
                       AIST_DDS_CERTS=str(other / 'c'), OPENSSL_CONF=str(no_ssl_conf)),
    }
    probes = {}
    for name, host in (('c', c), ('a', a), ('b', b)):
        argv = [PY, 'test/dds_probe.py', name, str(tmp_path / f'probe_{name}.json')]
        probes[name] = lab.start(host, argv + (['--inject'] if name == 'c' else []),
                                 {**probe_env[name], 'ROS_DOMAIN_ID': str(dom)},
                                 f'probe_{name}.log')
    code = run.wait(600)
    assert code == 0, log_tail(tmp_path / 'run_all.log')
    for p in probes.values():
        netns.stop(p)
    seen = {n: json.loads((tmp_path / f'probe_{n}.json').read_text()) for n in probes}
    # The probes work: a and b hear the graph (b across the link) and each other.
    for n in ('a', 'b'):
        assert seen[n]['received']['/fog/imu'] > 0, (n, seen[n])
        assert seen[n]['received']['/star_tracker/attitude'] > 0, (n, seen[n])
        assert {'a', 'b'} <= set(seen[n]['hello_from']) and 'c' not in seen[n]['hello_from']
    # The stranger published all along and heard nothing but itself.
    assert seen['c']['published'] > 50, seen['c']
    assert seen['c']['received'] == dict.fromkeys(seen['c']['received'], 0), seen['c']
    assert seen['c']['hello_from'] == ['c'], seen['c']
    # Nothing of it in the bag (the run's exit 0 also says the recorder recorded exactly
    # what the graph's nodes published).
    with AnyReader([out / 'bag'], default_typestore=typestore()) as reader:
        conns = [x for x in reader.connections if x.topic == '/diagnostics']
        ids = {s.hardware_id for x, _, raw in reader.messages(connections=conns)
               for s in reader.deserialize(raw, x.msgtype).status}
    assert ids and 'c' not in ids, ids
