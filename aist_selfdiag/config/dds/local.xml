<?xml version="1.0" encoding="UTF-8"?>
<!--
  aist_selfdiag: the default Fast DDS profile of a run on one host.

  The graph's data topics are reliable. A sample the transport drops (a reader's
  shared-memory port or socket full while it works through a burst) is resent only when
  the writer's next heartbeat is answered. Fast DDS's default heartbeat period is 3 s: on
  a low-rate topic with no later sample to carry a heartbeat, such as a 2 Hz star tracker
  in a fast replay, one drop stops the run for up to 3 s of wall time. At 0.1 s the cost
  is one small message per writer and reader ten times a second.

  Participants announce themselves every 0.25 s (Fast DDS's default: every 3 s after
  five initial announcements 0.1 s apart). A run's processes start within a second or
  two of one another, and one whose initial announcements went out before another's
  sockets were open was found only at the next periodic announcement: the graph's
  start waited about 3 s for it, and a reader outside the graph (a listener started
  before the run) sometimes matched a node only after a short run had ended. At 0.25 s
  the cost is one small message per participant four times a second.

  Every process of a run loads it (FASTRTPS_DEFAULT_PROFILES_FILE) unless the
  environment already names a profile, which then applies as given.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="aist_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="aist_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
