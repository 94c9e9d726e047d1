<?xml version="1.0" encoding="UTF-8"?>
<!--
  Eclipse Cyclone DDS configuration that keeps every packet on the loopback interface:
  multicast off, unicast discovery to 127.0.0.1 only.  Used by the tests and demos:

      export CYCLONEDDS_URI=file://$PWD/config/cyclonedds-loopback.xml

  For real robots, copy this file and replace 127.0.0.1 by the robots' and this PC's
  addresses (or remove <Peers> and set AllowMulticast to true on a trusted lab network).

  A stock ROS 2 node (Fast DDS, ROS 2's default) on this machine does not match with this file
  alone: it announces only the machine's non-loopback addresses.  Restrict it to 127.0.0.1 too:
  FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds-loopback.xml (docs/how-to/ros2-interop.md).
-->
<CycloneDDS xmlns="https://cdds.io/config"
            xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
            xsi:schemaLocation="https://cdds.io/config https://raw.githubusercontent.com/eclipse-cyclonedds/cyclonedds/master/etc/cyclonedds.xsd">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface address="127.0.0.1"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <DontRoute>true</DontRoute>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
