<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for large images on one machine (egoreg_ros, docs/ROS.md "Images without loss").
  Fast DDS's default shared-memory segment is 512 KB: a 640x480 bgr8 image (0.9 MB) does not fit,
  goes over loopback UDP as ~15 fragments, and a best-effort subscriber loses it whole when the
  socket buffer overflows. This profile gives every participant a 64 MB segment (about 70 such
  images in flight) and keeps UDPv4 for discovery and other hosts. It matters on the
  *publishing* side (the camera driver, ros2 bag play, egoreg bag play); give it to every
  process on the machine:
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(python3 -m egoreg_ros.ros.dds)
  (the localizer node and `egoreg bag play` use it by themselves when the variable is unset
  and the middleware is Fast DDS).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>egoreg_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>egoreg_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="egoreg_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>egoreg_shm</transport_id>
        <transport_id>egoreg_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
