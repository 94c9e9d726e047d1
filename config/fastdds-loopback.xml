<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for a stock ROS 2 node (rmw_fastrtps_cpp, ROS 2's default middleware) that
  talks to `mobius-formation robots` on the same machine with config/cyclonedds-loopback.xml:
  UDPv4 on 127.0.0.1 only (no shared memory, which Cyclone DDS does not speak), no multicast,
  unicast discovery to 127.0.0.1.  On the ROS 2 side:

      export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds-loopback.xml  # Fast DDS 2.x
      export FASTDDS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds-loopback.xml  # Fast DDS 3.x

  (ROS 2 Jazzy and Humble ship Fast DDS 2.x, which reads only the FASTRTPS_ name; Kilted and
  later ship 3.x.)

  Why: Fast DDS announces the addresses of the machine's non-loopback interfaces (even with
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), which a Cyclone DDS bound to 127.0.0.1 cannot
  use, so nothing matches.  Restricted to 127.0.0.1, it announces 127.0.0.1.
  See docs/how-to/ros2-interop.md (lab recipes: replace 127.0.0.1 by the PC's address).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="mobius_loopback" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>udp_loopback</transport_id>
        </userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
