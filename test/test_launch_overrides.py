"""``uav-launch`` graph arguments: ``node.name:=value`` reaches that node, nested names too."""

from __future__ import annotations

import pytest

from launch_scripts.launcher import GRAPHS, LaunchError, parse_overrides


def test_a_nested_parameter_goes_to_the_node_named_first() -> None:
    overrides = parse_overrides(['generator.camera.motion.mode:=static', 'generator.uavs:=5',
                                 'predictor.tracker.max_tracks:=10', 'use_sim_time:=false'],
                                GRAPHS['synthetic'])
    assert overrides == {
        'generator': ['camera.motion.mode:=static', 'uavs:=5', 'use_sim_time:=false'],
        'predictor': ['tracker.max_tracks:=10', 'use_sim_time:=false'],
    }


@pytest.mark.parametrize(('argument', 'message'), [
    ('planner.rate:=3', "no node 'planner' in this graph"),
    ('camera.motion.mode:=static', "no node 'camera' in this graph"),
    ('uavs=5', 'is not name:=value'),
])
def test_an_argument_for_no_node_of_the_graph_is_refused(argument: str, message: str) -> None:
    with pytest.raises(LaunchError, match=message):
        parse_overrides([argument], GRAPHS['synthetic'])
