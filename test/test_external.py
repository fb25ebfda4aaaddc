"""The graph across hosts without ROS: the shipped DDS profiles, their checks, the watch on
external nodes and the --external names."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from aist_selfdiag.runtime import external
from aist_selfdiag.runtime.config import ConfigError
from aist_selfdiag.runtime.graph import LIVE_NODES
from aist_selfdiag.runtime.processes import LOCAL_DDS_PROFILE
from aist_selfdiag.runtime.session import external_nodes

NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def default_writer_heartbeat(path: Path) -> tuple[str, str]:
    """(sec, nanosec) of the default data_writer profile's heartbeat period."""
    root = ET.parse(path).getroot()
    writers = [w for w in root.iter(f'{NS}data_writer')
               if w.get('is_default_profile') == 'true']
    assert len(writers) == 1, path
    hb = writers[0].find(f'{NS}times/{NS}heartbeatPeriod')
    return hb.findtext(f'{NS}sec'), hb.findtext(f'{NS}nanosec')


@pytest.mark.parametrize('name', sorted(external.PROFILES))
def test_cross_host_profiles_keep_the_local_writer_heartbeat(name):
    # A profile named by the environment replaces local.xml, so it must carry its
    # writer heartbeat, or a dropped sample on a low-rate topic waits 3 s.
    local = default_writer_heartbeat(LOCAL_DDS_PROFILE)
    assert local == ('0', '100000000')
    assert default_writer_heartbeat(external.resolve_profile(name)) == local


def test_peers_profile_needs_the_peer_address():
    path = external.resolve_profile('peers')
    prof = external.read_profile(path)
    assert prof.variables == ['AIST_DDS_PEER'] and not prof.uses_tls
    with pytest.raises(ConfigError, match='AIST_DDS_PEER'):
        external.check_profile(path, {})
    env = external.dds_environment(path, {})
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                   'FASTRTPS_DEFAULT_PROFILES_FILE': str(path)}
    external.check_profile(path, {'AIST_DDS_PEER': '10.0.0.2'})


def test_tls_profile_refuses_unreadable_certificates(tmp_path):
    path = external.resolve_profile('tls')
    prof = external.read_profile(path)
    assert prof.uses_tls and prof.server_address == '${AIST_DDS_SERVER}'
    env = {'AIST_DDS_SERVER': '127.0.0.1', 'AIST_DDS_CERTS': str(tmp_path)}
    env.update(external.dds_environment(path, env))
    assert Path(env['OPENSSL_CONF']).name == external.OPENSSL_CONF_FILE
    with pytest.raises(ConfigError, match='ca.crt cannot be read'):
        external.check_profile(path, env)
    for name in ('ca.crt', 'host.crt', 'host.key'):
        (tmp_path / name).write_text('x')
    external.check_profile(path, env)
    assert external.serves_discovery(prof, env)
    assert not external.serves_discovery(prof, {**env, 'AIST_DDS_SERVER': '192.0.2.1'})


def test_a_tls_block_without_a_ca_is_refused(tmp_path):
    path = tmp_path / 'p.xml'
    path.write_text(f'<dds xmlns="{NS[1:-1]}"><profiles><transport_descriptors>'
                    '<transport_descriptor><tls><cert_chain_file>a</cert_chain_file></tls>'
                    '</transport_descriptor></transport_descriptors></profiles></dds>')
    with pytest.raises(ConfigError, match='without verify_file'):
        external.check_profile(path, {'OPENSSL_CONF': str(path)})


def test_watch_reports_lost_and_doubled_nodes():
    w = external.ExternalWatch(('calibrator', 'noise_estimator'), settle_s=3.0)
    assert w.update(['orchestrator', 'calibrator'], now=0.0) == ''
    assert w.missing() == ['noise_estimator']
    assert w.update(['calibrator', 'noise_estimator'], now=1.0) == ''
    assert w.update(['calibrator'], now=10.0) == ''
    assert 'noise_estimator lost' in w.update(['calibrator'], now=13.0)  # no other went
    assert 'calibrator, noise_estimator lost' in w.update([], now=13.5)
    assert 'calibrator is on the graph 2 times' in w.update(['calibrator', 'calibrator'])


def test_watch_names_every_node_of_a_lost_host():
    """The nodes of a host that is gone leave the graph up to an announcement period
    apart; the loss is reported once they have had the time to go, all of them named."""
    w = external.ExternalWatch(('calibrator', 'noise_estimator'), settle_s=3.0)
    assert w.update(['calibrator', 'noise_estimator'], now=0.0) == ''
    assert w.update(['calibrator'], now=10.0) == ''  # the first one gone: settling
    assert w.update([], now=11.9) == ''
    assert 'calibrator, noise_estimator lost' in w.update([], now=13.0)
    back = external.ExternalWatch(('calibrator',), settle_s=3.0)
    back.update(['calibrator'], now=0.0)
    assert back.update([], now=1.0) == '' and back.update(['calibrator'], now=2.0) == ''
    assert back.update([], now=4.5) == ''  # a new loss settles from its own start


def test_external_names_are_nodes_of_the_run():
    assert external_nodes('calibrator, noise_estimator,calibrator', LIVE_NODES) == \
        ('calibrator', 'noise_estimator')
    assert external_nodes(None, LIVE_NODES) == ()
    with pytest.raises(ConfigError, match='calibrater is not a node'):
        external_nodes('calibrater', LIVE_NODES)


def test_node_entry_points_prepare_the_dds_environment(tmp_path):
    from aist_selfdiag.runtime.entry import prepare_environment

    env: dict[str, str] = {}
    prepare_environment(env)  # no profile named: the local one, as run_all.py's children
    assert env == {'FASTRTPS_DEFAULT_PROFILES_FILE': str(LOCAL_DDS_PROFILE)}
    tls = str(external.resolve_profile('tls'))
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': tls, 'AIST_DDS_SERVER': '127.0.0.1',
           'AIST_DDS_CERTS': str(tmp_path)}
    with pytest.raises(ConfigError, match='cannot be read'):
        prepare_environment(env)
    assert Path(env['OPENSSL_CONF']).name == external.OPENSSL_CONF_FILE
    for name in ('ca.crt', 'host.crt', 'host.key'):
        (tmp_path / name).write_text('x')
    prepare_environment(env)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == tls
