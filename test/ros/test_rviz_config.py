"""``config/uav_traj.rviz`` shows the default graph without setup.

The topics it names are compared with the publishers that a generator and a predictor with
default parameters actually create (nodes constructed in-process, never spun), so a renamed
topic or a changed QoS breaks this test instead of leaving an empty RViz display.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

pytestmark = pytest.mark.ros

RVIZ = Path('config') / 'uav_traj.rviz'
#: RViz2 display class -> the message type it subscribes to.
DISPLAY_TYPES = {
    'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
    'rviz_default_plugins/Path': 'nav_msgs/msg/Path',
    'rviz_default_plugins/PointStamped': 'geometry_msgs/msg/PointStamped',
}


def _displays(displays: list[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    """Every display of an RViz display list, groups (``Displays`` inside) flattened."""
    for display in displays:
        yield display
        yield from _displays(display.get('Displays', []))


@pytest.fixture
def rviz(project_root: Path) -> dict[str, Any]:
    with (project_root / RVIZ).open(encoding='utf-8') as handle:
        return yaml.safe_load(handle)


@pytest.fixture
def default_publishers(ros_context: Any) -> dict[str, Any]:
    """``{topic: rclpy Publisher}`` of a generator and a predictor with default parameters."""
    from rclpy.parameter import Parameter

    from uav_predict.ros.predictor_node import PredictorNode
    from uav_synth.ros.generator_node import GeneratorNode

    nodes = [GeneratorNode(context=ros_context.context)]
    try:
        # use_model only picks what predicts (no torch load here), not what is published
        nodes.append(PredictorNode(context=ros_context.context,
                                   parameter_overrides=[Parameter('use_model', value=False)]))
        return {publisher.topic_name: publisher
                for node in nodes for publisher in node.publishers}
    finally:
        for node in nodes:
            node.destroy_node()


def _type_name(msg_type: type) -> str:
    return f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'


def test_fixed_frame_is_the_generators_world_frame(rviz: dict[str, Any],
                                                   project_root: Path) -> None:
    from uav_synth.ros.generator_config import GeneratorNodeConfig

    fixed = rviz['Visualization Manager']['Global Options']['Fixed Frame']
    assert fixed == 'world' == GeneratorNodeConfig().world_frame
    params = yaml.safe_load((project_root / 'config' / 'generator.yaml').read_text('utf-8'))
    assert params['generator']['ros__parameters']['world_frame'] == fixed
    manager = rviz['Visualization Manager']
    frames = [d['Reference Frame'] for d in _displays(manager['Displays'])
              if 'Reference Frame' in d] + [manager['Views']['Current']['Target Frame']]
    assert set(frames) == {'<Fixed Frame>'}, frames


def test_tf_display_is_enabled(rviz: dict[str, Any]) -> None:
    tf = [d for d in _displays(rviz['Visualization Manager']['Displays'])
          if d['Class'] == 'rviz_default_plugins/TF']
    assert len(tf) == 1 and tf[0]['Enabled'] and tf[0]['Frames']['All Enabled'], tf


def test_every_topic_is_published_by_default_with_a_matching_type_and_qos(
        rviz: dict[str, Any], default_publishers: dict[str, Any]) -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from uav_predict.ros.predictor_config import PredictorNodeConfig, prediction_topics
    from uav_synth.ros.generator_config import GeneratorNodeConfig, target_namespace

    named = {}
    for display in _displays(rviz['Visualization Manager']['Displays']):
        if 'Topic' not in display:
            continue
        topic = display['Topic']['Value']
        assert display['Class'] in DISPLAY_TYPES, display
        assert topic in default_publishers, (topic, sorted(default_publishers))
        publisher = default_publishers[topic]
        assert _type_name(publisher.msg_type) == DISPLAY_TYPES[display['Class']], topic
        # what RViz asks for must be offered, or the display stays empty without an error
        qos = publisher.qos_profile
        if display['Topic']['Reliability Policy'] == 'Reliable':
            assert qos.reliability == ReliabilityPolicy.RELIABLE, topic
        if display['Topic']['Durability Policy'] == 'Transient Local':
            assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL, topic
        assert display['Enabled'], topic
        named[topic] = display['Class']
    # and it shows what is there to see: the generator's scene and truth, the predictions
    ns = target_namespace(GeneratorNodeConfig(), 0)
    _, markers, path = prediction_topics(PredictorNodeConfig().observation_topics[0])
    assert {f'{ns}/markers', f'{ns}/ground_truth', markers, path} <= set(named), named
