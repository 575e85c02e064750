# Parameters of the evaluator node (uav_predict.ros.evaluator_node); see its docstring.
# `bag` has no useful default: pass it (uav-launch evaluate_bag bag:=<folder>, or the launch
# argument of evaluate_bag.launch.py).
evaluator:
  ros__parameters:
    bag: ''
    topic: ''               # empty: /uav/observation if the bag has it, else /camera/detections
    predictions_topic: ''    # empty: <topic>/prediction (<topic>/predictions for detection clouds)
    output_dir: evaluation_live
    overwrite: false       # true: replace an output_dir holding an earlier evaluation
    model: predictor
    rate: 0.0              # 0: as fast as possible with flow control; r > 0: bag speed x r
    max_in_flight: 8       # flow control: observations allowed without a prediction yet
    timeout_s: 5.0         # then a due prediction counts as missing and the replay stops
    startup_timeout_s: 20.0
    predictor_node: /predictor  # only it may publish on the topics read (else: no metrics, exit 1)
    predictor_pid: 0            # its process id, checked in its gids (uav-launch sets it)
    expected_model: ''     # e.g. rnn_mdn: the predictor must report it on <predictor_node>/model
    progress: true         # tqdm bar over the observations sent (only on a terminal)
    observed: 8
    future: 12
    stride: 5
    clean_threshold_px: 15.0
