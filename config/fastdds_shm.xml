<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for large messages between processes on one machine (images, clouds, the
  geometry tokens): a shared-memory transport with a segment big enough for several 5 MB
  samples, so a sample crosses in one piece instead of as hundreds of 64 KB UDP fragments.
  UDPv4 stays for discovery and for peers on other hosts.

  Use (every process of the graph, the cameras' drivers included):
    export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
    export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds_shm.xml
  bench/bench_dds.py measures 5 MB messages with and without it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>magp_shm</transport_id>
      <type>SHM</type>
      <!-- bytes per participant segment: room for several 5 MB samples in flight -->
      <segment_size>67108864</segment_size>
      <port_queue_capacity>256</port_queue_capacity>
      <maxMessageSize>67108864</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>magp_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="magp_large_data" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>magp_shm</transport_id>
        <transport_id>magp_udp</transport_id>
      </userTransports>
    </rtps>
  </participant>
</profiles>
