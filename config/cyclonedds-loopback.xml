<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Cyclone DDS profile for tests, the demo and a single-host cell: loopback
  only. Interface lo, no multicast (discovery by unicast to 127.0.0.1),
  participant indices assigned automatically so several processes share the
  host. Select it with CYCLONEDDS_URI=file:///path/to/cyclonedds-loopback.xml
  or with outputs.dds.profile in the cell file.
-->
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
      <MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
