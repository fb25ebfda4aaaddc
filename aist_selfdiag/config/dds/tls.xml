<?xml version="1.0" encoding="UTF-8"?>
<!--
  aist_selfdiag: the graph across hosts over TCP with TLS, discovery through a server.

  Every process of the run loads this file as its default participant profile:
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT  (the profile decides, not rmw)
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/tls.xml
    export AIST_DDS_SERVER=<address of the host that runs the discovery server>
    export AIST_DDS_CERTS=<folder with ca.crt, host.crt, host.key (scripts/make_certs.py)>
  The discovery server is the participant profile aist_discovery_server below, on TCP
  port 42100 of AIST_DDS_SERVER; run_all.py starts it when that address is one of its
  host's. Each node listens on a TCP port of its own (chosen by the system) and
  connects to its peers directly; every connection, discovery included, is TLS 1.2 or
  1.3 with certificates checked against ca.crt. No UDP, no multicast, no shared memory.
  A peer silent for the lease duration (10 s) is dropped from the graph.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>aist_tls</transport_id>
        <type>TCPv4</type>
        <listening_ports><port>0</port></listening_ports>
        <!-- The lockstep is many small request/answer exchanges: no Nagle delay. -->
        <enable_tcp_nodelay>true</enable_tcp_nodelay>
        <tls>
          <verify_file>${AIST_DDS_CERTS}/ca.crt</verify_file>
          <cert_chain_file>${AIST_DDS_CERTS}/host.crt</cert_chain_file>
          <private_key_file>${AIST_DDS_CERTS}/host.key</private_key_file>
          <verify_mode><verify>VERIFY_PEER</verify></verify_mode>
          <options>
            <option>DEFAULT_WORKAROUNDS</option>
            <option>NO_COMPRESSION</option>
            <option>NO_SSLV2</option>
            <option>NO_SSLV3</option>
            <option>NO_TLSV1</option>
            <option>NO_TLSV1_1</option>
          </options>
          <handshake_role>DEFAULT</handshake_role>
        </tls>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>aist_tls_server</transport_id>
        <type>TCPv4</type>
        <listening_ports><port>42100</port></listening_ports>
        <enable_tcp_nodelay>true</enable_tcp_nodelay>
        <tls>
          <verify_file>${AIST_DDS_CERTS}/ca.crt</verify_file>
          <cert_chain_file>${AIST_DDS_CERTS}/host.crt</cert_chain_file>
          <private_key_file>${AIST_DDS_CERTS}/host.key</private_key_file>
          <verify_mode><verify>VERIFY_PEER</verify></verify_mode>
          <options>
            <option>DEFAULT_WORKAROUNDS</option>
            <option>NO_COMPRESSION</option>
            <option>NO_SSLV2</option>
            <option>NO_SSLV3</option>
            <option>NO_TLSV1</option>
            <option>NO_TLSV1_1</option>
          </options>
          <handshake_role>DEFAULT</handshake_role>
        </tls>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="aist_tls_node" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>aist_tls</transport_id>
        </userTransports>
        <builtin>
          <discovery_config>
            <discoveryProtocol>CLIENT</discoveryProtocol>
            <discoveryServersList>
              <RemoteServer prefix="44.53.00.5f.45.50.52.4f.53.49.4d.41">
                <metatrafficUnicastLocatorList>
                  <locator>
                    <tcpv4>
                      <address>${AIST_DDS_SERVER}</address>
                      <physical_port>42100</physical_port>
                      <port>42100</port>
                    </tcpv4>
                  </locator>
                </metatrafficUnicastLocatorList>
              </RemoteServer>
            </discoveryServersList>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>2</sec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>

    <participant profile_name="aist_discovery_server">
      <rtps>
        <prefix>44.53.00.5f.45.50.52.4f.53.49.4d.41</prefix>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>aist_tls_server</transport_id>
        </userTransports>
        <builtin>
          <discovery_config>
            <discoveryProtocol>SERVER</discoveryProtocol>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>2</sec></leaseAnnouncement>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator>
              <tcpv4>
                <address>${AIST_DDS_SERVER}</address>
                <physical_port>42100</physical_port>
                <port>42100</port>
              </tcpv4>
            </locator>
          </metatrafficUnicastLocatorList>
        </builtin>
      </rtps>
    </participant>

    <!-- Writers' heartbeat 0.1 s, as in local.xml (this profile replaces it): a sample
         dropped on a low-rate topic is resent at once instead of after up to 3 s. -->
    <data_writer profile_name="aist_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
