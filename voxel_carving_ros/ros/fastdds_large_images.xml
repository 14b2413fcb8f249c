<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for large images between processes (voxel_carving_ros).

  Fast DDS's default shared-memory segment is 512 KB per participant, and the SENDER's segment holds
  what it publishes: a 640x480 rgb8 image (921,600 bytes) does not fit, so it goes over UDP in 64 KB
  fragments instead, where best-effort readers lose most of them and reliable ones get them late, in
  bursts (README, "Large images between processes"). This profile gives every participant a 64 MB
  segment (address space; only what is used is touched) and keeps UDPv4 for discovery and other hosts.

  carver_node, silhouette_node and `voxel-carving replay` use it unless FASTRTPS_DEFAULT_PROFILES_FILE
  or FASTDDS_DEFAULT_PROFILES_FILE is set. Camera drivers need it too (it is the publisher's segment
  that counts):  export FASTRTPS_DEFAULT_PROFILES_FILE=$(voxel-carving fastdds-profile)
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>vc_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>vc_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="voxel_carving_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>vc_shm_large</transport_id>
        <transport_id>vc_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
