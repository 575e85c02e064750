"""The data the predictors learn from and are scored on: annotation readers
(:mod:`~uav_predict.data.annotations`), the windows of the evaluation protocol and of training
(:mod:`~uav_predict.data.windows`), training-data augmentation
(:mod:`~uav_predict.data.augment`) and the tracks of a synthetic dataset
(:mod:`~uav_predict.data.synthetic`).
"""
