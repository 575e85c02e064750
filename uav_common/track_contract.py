"""The markers of the track contract between nodes (docs/ROS_INTERFACE.md, "Track contract").

Per target (``geometry_msgs/PointStamped``): pixels in ``point.x``, ``point.y`` and
``point.z = 0``; NaN pixels are a frame in which the target was not detected (the track
coasts); NaN pixels with ``point.z = END_OF_TRACK_Z`` end the track. Per camera frame
(``PointCloud2`` with ``id``, ``u``, ``v``): an id absent from a frame was not detected in
it; a NaN point of an id ends its track.
"""

#: ``point.z`` of a NaN observation that ends its track (a plain NaN observation coasts).
END_OF_TRACK_Z = 1.0
