"""
The DDS transport defaults of every dsmfnnc_ros process (no rclpy import: applied before ROS starts).

Why: with Fast DDS's shared-memory (SHM) transport, a peer SIGKILLed while it held the interprocess
mutex of an SHM port blocks every publish() into that port for 1 s (Fast DDS's boost lock timeout),
and rclpy holds the GIL in publish(), so every thread of the publishing node stops -- the CAN
bridge's command-timeout thread included (docs/can.md, "The bridge and DDS").

Two settings, each only if the user has not set it:

* ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: Fast DDS's built-in transports without SHM.  Read only for a
  participant on the built-in transports (the default SUBNET range; not exercised on the development
  machines, which allow no multicast); rmw_fastrtps 8.4 configures its own transports (SHM + UDPv4)
  under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, and then this variable has no effect.
* ``FASTRTPS_DEFAULT_PROFILES_FILE`` = the packaged ``data/fastdds_udp_user_traffic.xml``: user data
  offered on UDPv4 unicast locators only, which keeps topics off SHM in every discovery range, over one
  UDPv4 transport with ``non_blocking_send`` (a peer host the kernel cannot resolve fills the socket's
  send buffer; a blocking send then held publish(), and the GIL, until the peer was back).

A user's own ``FASTRTPS_DEFAULT_PROFILES_FILE`` (or ``FASTDDS_DEFAULT_PROFILES_FILE``) wins.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

BUILTIN_TRANSPORTS_ENV = 'FASTDDS_BUILTIN_TRANSPORTS'
BUILTIN_TRANSPORTS_DEFAULT = 'UDPv4'
PROFILES_FILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
PROFILES_FILE_ENV_NEW = 'FASTDDS_DEFAULT_PROFILES_FILE'     # the Fast DDS 3 name; either one is the user's choice
UDP_PROFILE_PATH = Path(__file__).resolve().parent / 'data' / 'fastdds_udp_user_traffic.xml'


def apply_transport_defaults(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Set the two defaults in ``environ`` (os.environ) where unset; returns what is now in effect."""
    env = os.environ if environ is None else environ
    env.setdefault(BUILTIN_TRANSPORTS_ENV, BUILTIN_TRANSPORTS_DEFAULT)
    if not (env.get(PROFILES_FILE_ENV) or env.get(PROFILES_FILE_ENV_NEW)):
        if not UDP_PROFILE_PATH.is_file():
            raise FileNotFoundError(f'the packaged Fast DDS profile is missing: {UDP_PROFILE_PATH}')
        env[PROFILES_FILE_ENV] = str(UDP_PROFILE_PATH)
    return {k: env[k] for k in (BUILTIN_TRANSPORTS_ENV, PROFILES_FILE_ENV, PROFILES_FILE_ENV_NEW) if env.get(k)}


def describe(environ: MutableMapping[str, str] | None = None) -> str:
    """One line for a node's start-up log: which transport settings this process runs with."""
    env = os.environ if environ is None else environ
    profile = env.get(PROFILES_FILE_ENV) or env.get(PROFILES_FILE_ENV_NEW)
    if profile and Path(profile).resolve() == UDP_PROFILE_PATH:
        profile_text = 'topics on UDPv4 locators (packaged profile)'
    elif profile:
        profile_text = f'user profile {profile}'
    else:
        profile_text = 'no profile (Fast DDS default locators, SHM included)'
    return f"DDS: {profile_text}; {BUILTIN_TRANSPORTS_ENV}={env.get(BUILTIN_TRANSPORTS_ENV, '(unset)')}"
