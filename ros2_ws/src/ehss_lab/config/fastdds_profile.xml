<?xml version="1.0" encoding="UTF-8"?>
<!--
  The Fast DDS profile of the ehss-hil lab (docs/plant.md "Fast DDS profile"). Every ROS process the lab
  starts reads it: ehss_lab.runtime.apply_containment() points FASTDDS_DEFAULT_PROFILES_FILE here (and
  tools/setup.sh writes the same line into ehss-env.sh). EHSS_FASTDDS_PROFILE=none runs without it
  (the baseline of `tools/ehss bench realtime`), EHSS_FASTDDS_PROFILE=/path/to/other.xml uses another.

  Only what ROS QoS leaves to the middleware is set here: rmw_fastrtps applies the ROS QoS of each
  publisher and subscription (reliability, history, depth, durability) on top of these defaults, so the
  lab QoS (ehss_common.qos) and every public name are unchanged, and a process without this profile
  (an external controller, Foxglove, ros2 topic) still matches the lab's topics.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <!-- user data between the lab's processes on this host: shared memory. The segment (where this
           process's outgoing samples wait until every reader took them) and each reader's port queue are
           4 x Fast DDS's defaults (512 KiB, 512 descriptors): with best-effort readers (the lab's
           subscriptions) a sample is lost only when a reader's queue is full, so a reader may now be
           off the CPU ~2048 samples long (~0.9 s for the recorder at 2.3 messages a tick) -->
      <transport_descriptor>
        <transport_id>ehss_shm</transport_id>
        <type>SHM</type>
        <segment_size>2097152</segment_size>
        <port_queue_capacity>2048</port_queue_capacity>
      </transport_descriptor>
      <!-- discovery (and peers on no shared memory) over UDPv4; ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
           keeps it on 127.0.0.1 -->
      <transport_descriptor>
        <transport_id>ehss_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="ehss_participant" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>ehss_shm</transport_id>
          <transport_id>ehss_udp</transport_id>
        </userTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
