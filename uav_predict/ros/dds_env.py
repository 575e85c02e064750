"""Loopback-only DDS environment for tests, benchmarks and local runs.

Default DDS discovery multicasts out of the machine's network interface. Everything in this
project that starts DDS for testing uses :func:`loopback_dds_env` (for subprocesses) or
:func:`apply_loopback_dds_env` (in-process, before ``rclpy.init``): discovery limited to
localhost, the Fast DDS profile ``config/fastdds_loopback.xml`` (UDPv4 whitelisted to
127.0.0.1 plus shared memory, builtin transports off, initial peer 127.0.0.1) and a random
``ROS_DOMAIN_ID`` so parallel runs of several engineers do not see each other.

No ROS import here: the environment must be set before the middleware loads.
"""

from __future__ import annotations

import os
import random
from collections.abc import Mapping
from pathlib import Path

from uav_predict.errors import UavPredictError

PROFILE_NAME = 'fastdds_loopback.xml'
#: Domain ids drawn by :func:`random_domain_id` (inclusive); 0 is the ROS default, kept free.
DOMAIN_ID_RANGE = (1, 100)


def profile_path() -> Path:
    """The loopback Fast DDS profile: the source tree's copy, else the installed share copy.

    Raises:
        UavPredictError: If neither exists.
    """
    candidates = [Path(__file__).resolve().parents[2] / 'config' / PROFILE_NAME]
    if candidates[0].is_file():
        return candidates[0]
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('uav_predict'))
        candidates.append(share / 'config' / PROFILE_NAME)
    except (ImportError, LookupError, OSError):
        pass  # not installed through the ament index (or AMENT_PREFIX_PATH unset)
    for candidate in candidates[1:]:
        if candidate.is_file():
            return candidate
    msg = f'Fast DDS loopback profile not found (looked in {", ".join(map(str, candidates))})'
    raise UavPredictError(msg)


def random_domain_id(rng: random.Random | None = None) -> int:
    """A domain id in :data:`DOMAIN_ID_RANGE`, from ``rng`` or the OS entropy source."""
    rng = rng or random.SystemRandom()
    return rng.randint(*DOMAIN_ID_RANGE)


def loopback_dds_env(domain_id: int | None = None,
                     base: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``base`` (default ``os.environ``) with the loopback DDS settings applied.

    Args:
        domain_id: ``ROS_DOMAIN_ID``; a random one from :data:`DOMAIN_ID_RANGE` if None.
        base: The environment to start from.
    """
    env = dict(os.environ if base is None else base)
    profile = str(profile_path())
    env.update({
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_STATIC_PEERS': '',
        'ROS_DOMAIN_ID': str(random_domain_id() if domain_id is None else domain_id),
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        # Fast DDS 2.14 reads the FASTRTPS_ name; later releases read FASTDDS_. Set both.
        'FASTRTPS_DEFAULT_PROFILES_FILE': profile,
        'FASTDDS_DEFAULT_PROFILES_FILE': profile,
        # The profile must be the only source of transports: no env-var override of it.
        'RMW_FASTRTPS_USE_QOS_FROM_XML': '0',
    })
    env.pop('FASTDDS_BUILTIN_TRANSPORTS', None)
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def apply_loopback_dds_env(domain_id: int | None = None) -> dict[str, str]:
    """Apply :func:`loopback_dds_env` to ``os.environ`` (call before ``rclpy.init``).

    Returns:
        The variables that were set (the full environment after the change).
    """
    env = loopback_dds_env(domain_id)
    for key in ('FASTDDS_BUILTIN_TRANSPORTS', 'ROS_LOCALHOST_ONLY'):
        os.environ.pop(key, None)
    os.environ.update(env)
    return env


def domain_id() -> int:
    """The ``ROS_DOMAIN_ID`` currently in ``os.environ`` (0 when unset)."""
    try:
        return int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    except ValueError as exc:
        msg = f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]!r} is not an integer'
        raise UavPredictError(msg) from exc
