<?xml version="1.0" encoding="UTF-8"?>
<!--
  aist_selfdiag: the graph across two hosts over UDP, discovery by initial peers.

  Every process of the run (the orchestrator, each node) loads this file as its default
  participant profile:
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT  (the profile decides, not rmw)
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/peers.xml
    export AIST_DDS_PEER=<the other host's address>
  Announcements go to this host (127.0.0.1) and to the other host, to the discovery ports
  of the first 32 participants of the domain on each (ROS_DOMAIN_ID must be the same on
  both). No multicast, no shared memory: only UDP to the peers named here. A peer silent
  for the lease duration (10 s) is dropped from the graph.
  Not encrypted and open to anyone on the link: see tls.xml for a closed graph.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>aist_udp</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="aist_peers" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>aist_udp</transport_id>
        </userTransports>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>2</sec></leaseAnnouncement>
          </discovery_config>
          <!-- A unicast locator only: no multicast listener is opened. -->
          <metatrafficUnicastLocatorList>
            <locator><udpv4/></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
            <locator><udpv4><address>${AIST_DDS_PEER}</address></udpv4></locator>
          </initialPeersList>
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
