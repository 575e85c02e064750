"""Loopback-only DDS environment for tests, benchmarks and local runs.

Default DDS discovery multicasts out of the machine's network interface. Everything in this
project that starts DDS for testing uses :func:`loopback_dds_env` (for subprocesses) or
:func:`apply_loopback_dds_env` (in-process, before ``rclpy.init``): discovery limited to
localhost, the Fast DDS profile ``config/fastdds_loopback.xml`` (UDPv4 whitelisted to
127.0.0.1 plus shared memory, builtin transports off, initial peer 127.0.0.1) and a random
``ROS_DOMAIN_ID`` so parallel runs of several engineers do not see each other.

``keep_domain_id=True`` (``uav-launch --loopback``) keeps a ``ROS_DOMAIN_ID`` that the user
set in the environment (so other tools on that domain, e.g. RViz, see the graph) and draws a
random one only when it is unset or empty. Tests leave it False: a test always gets a domain
of its own, whatever the shell exports.

``UAV_TRAJ_DOMAIN_ID_RANGE=LO-HI`` narrows the random draws to that part of
:data:`DOMAIN_ID_RANGE` (in this process and in every process started with its environment):
the test suite gives each of its parallel workers a range of its own, so that no two workers'
nodes ever meet on one domain.

No ROS import here: the environment must be set before the middleware loads.
"""

from __future__ import annotations

import os
import random
from collections.abc import Mapping
from pathlib import Path

from uav_common.errors import UavTrajError

PROFILE_NAME = 'fastdds_loopback.xml'
#: Domain ids drawn by :func:`random_domain_id` (inclusive); 0 is the ROS default, kept free.
DOMAIN_ID_RANGE = (1, 100)
#: Environment variable that narrows :data:`DOMAIN_ID_RANGE` for the random draws (``LO-HI``).
DOMAIN_ID_RANGE_VAR = 'UAV_TRAJ_DOMAIN_ID_RANGE'
#: Largest ``ROS_DOMAIN_ID`` accepted from the user (Fast DDS's port formula ends at 232).
MAX_DOMAIN_ID = 232


class DdsEnvError(UavTrajError):
    """No loopback profile to point at, or a ``ROS_DOMAIN_ID`` that is not a domain id."""


def profile_path() -> Path:
    """The loopback Fast DDS profile: the source tree's copy, else the installed share copy.

    Raises:
        DdsEnvError: If neither exists.
    """
    candidates = [Path(__file__).resolve().parents[1] / 'config' / PROFILE_NAME]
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
    raise DdsEnvError(msg)


def domain_id_range(base: Mapping[str, str] | None = None) -> tuple[int, int]:
    """The ids (inclusive) that :func:`random_domain_id` draws from.

    :data:`DOMAIN_ID_RANGE`, or the part of it that ``UAV_TRAJ_DOMAIN_ID_RANGE`` (``LO-HI``)
    in ``base`` (default ``os.environ``) names.

    Raises:
        DdsEnvError: If that variable is set but is not such a range.
    """
    env = os.environ if base is None else base
    text = env.get(DOMAIN_ID_RANGE_VAR, '').strip()
    if not text:
        return DOMAIN_ID_RANGE
    low_text, _, high_text = text.partition('-')
    try:
        low, high = int(low_text), int(high_text)
    except ValueError:
        low, high = 0, -1
    if not DOMAIN_ID_RANGE[0] <= low <= high <= DOMAIN_ID_RANGE[1]:
        msg = (f'{DOMAIN_ID_RANGE_VAR}={text!r} is not LO-HI within '
               f'{DOMAIN_ID_RANGE[0]}-{DOMAIN_ID_RANGE[1]}')
        raise DdsEnvError(msg)
    return low, high


def random_domain_id(rng: random.Random | None = None,
                     base: Mapping[str, str] | None = None) -> int:
    """A domain id in :func:`domain_id_range` of ``base``, from ``rng`` or the OS entropy."""
    rng = rng or random.SystemRandom()
    return rng.randint(*domain_id_range(base))


def user_domain_id(base: Mapping[str, str] | None = None) -> int | None:
    """The ``ROS_DOMAIN_ID`` set in ``base`` (default ``os.environ``), None if unset or empty.

    Raises:
        DdsEnvError: If it is set but not an integer in 0..:data:`MAX_DOMAIN_ID`.
    """
    env = os.environ if base is None else base
    text = env.get('ROS_DOMAIN_ID', '').strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_DOMAIN_ID:
        msg = f'ROS_DOMAIN_ID={text!r} is not an integer in 0..{MAX_DOMAIN_ID}'
        raise DdsEnvError(msg)
    return value


def loopback_dds_env(domain_id: int | None = None,
                     base: Mapping[str, str] | None = None, *,
                     keep_domain_id: bool = False) -> dict[str, str]:
    """A copy of ``base`` (default ``os.environ``) with the loopback DDS settings applied.

    Args:
        domain_id: ``ROS_DOMAIN_ID``; if None, the user's (``keep_domain_id``) or a random
            one from :func:`domain_id_range`.
        base: The environment to start from.
        keep_domain_id: Keep a ``ROS_DOMAIN_ID`` set in ``base`` (see the module docstring).

    Raises:
        DdsEnvError: If ``keep_domain_id`` and ``base`` has an invalid ``ROS_DOMAIN_ID``, or
            a random id is drawn and ``UAV_TRAJ_DOMAIN_ID_RANGE`` is invalid.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None and keep_domain_id:
        domain_id = user_domain_id(env)
    profile = str(profile_path())
    env.update({
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_STATIC_PEERS': '',
        'ROS_DOMAIN_ID': str(random_domain_id(base=env) if domain_id is None else domain_id),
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


def apply_loopback_dds_env(domain_id: int | None = None, *,
                           keep_domain_id: bool = False) -> dict[str, str]:
    """Apply :func:`loopback_dds_env` to ``os.environ`` (call before ``rclpy.init``).

    Returns:
        The variables that were set (the full environment after the change).
    """
    env = loopback_dds_env(domain_id, keep_domain_id=keep_domain_id)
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
        raise DdsEnvError(msg) from exc
