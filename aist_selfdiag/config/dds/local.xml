<?xml version="1.0" encoding="UTF-8"?>
<!--
  aist_selfdiag: the default Fast DDS profile of a run on one host.

  The graph's data topics are reliable. A sample the transport drops (a reader's
  shared-memory port or socket full while it works through a burst) is resent only when
  the writer's next heartbeat is answered. Fast DDS's default heartbeat period is 3 s: on
  a low-rate topic with no later sample to carry a heartbeat, such as a 2 Hz star tracker
  in a fast replay, one drop stops the run for up to 3 s of wall time. At 0.1 s the cost
  is one small message per writer and reader ten times a second.

  Every process of a run loads it (FASTRTPS_DEFAULT_PROFILES_FILE) unless the
  environment already names a profile, which then applies as given.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="aist_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
