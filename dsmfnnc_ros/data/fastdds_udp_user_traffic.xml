<?xml version="1.0" encoding="UTF-8" ?>
<!--
  dsmfnnc_ros default Fast DDS profile (dsmfnnc_ros/dds.py, docs/can.md "The bridge and DDS").

  User data (topics, services) is offered on UDPv4 unicast locators only, so no peer ever pushes our
  messages into a Fast DDS shared-memory port.  A process SIGKILLed while it held a shared-memory
  port's interprocess mutex blocks every publisher into that port for 1 s, and rclpy holds the GIL in
  publish(), which froze the whole CAN bridge.  rmw_fastrtps 8.4 (Jazzy) adds the shared-memory
  transport itself when ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and then ignores
  FASTDDS_BUILTIN_TRANSPORTS, so the locators, not the transport list, are what keeps data off it.

  The participant's one transport is a UDPv4 transport of our own (no built-in transports, so no SHM
  either) with non_blocking_send: a send that finds the socket's buffer full drops that datagram (DDS
  reliability resends what needs it) instead of waiting.  With the built-in transports, a peer host the
  kernel could not resolve (a pulled cable, an unanswered ARP exchange after a re-plug) filled the
  socket's send buffer and publish() blocked, GIL held, for as long as that lasted: the controller's
  loop stood still 1.58-1.68 s of 2 s unanswered ARP (3 of 3 runs, the kernel's default ARP queue);
  with this transport it kept its period (test_two_hosts.py, docs/two_hosts.md).

  Address 0.0.0.0 means every local interface (one machine or several; tested on loopback and across two
  network namespaces joined by a veth pair, docs/two_hosts.md).
  Set FASTRTPS_DEFAULT_PROFILES_FILE to a profile of your own to replace this one.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>dsmfnnc_udpv4_non_blocking</transport_id>
      <type>UDPv4</type>
      <non_blocking_send>true</non_blocking_send>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="dsmfnnc_udp_user_traffic" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>dsmfnnc_udpv4_non_blocking</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <defaultUnicastLocatorList>
        <locator>
          <udpv4>
            <address>0.0.0.0</address>
          </udpv4>
        </locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
