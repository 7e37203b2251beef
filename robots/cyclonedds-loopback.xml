<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS on this machine only: the loopback interface, no multicast, 127.0.0.1 the only
     peer. The tests set CYCLONEDDS_URI to this file (docs/ros2.md shows a robot network's). -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>31</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
