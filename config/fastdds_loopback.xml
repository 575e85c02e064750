<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 profile that keeps every uav-traj DDS packet on this machine.

  Used by every test and benchmark (uav_common.dds_env points FASTRTPS_DEFAULT_PROFILES_FILE
  here) together with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID.
  - the builtin transports are off, so Fast DDS opens no sockets on other interfaces;
  - the only UDP transport is whitelisted to 127.0.0.1;
  - shared memory carries the data between processes on this host;
  - discovery goes unicast to the initial peer 127.0.0.1 instead of the default multicast group.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>uav_traj_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>uav_traj_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="uav_traj_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>uav_traj_udp_loopback</transport_id>
          <transport_id>uav_traj_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
