"""Predictors: every model behind one interface (see :mod:`uav_predict.predictors.base`)."""
