"""THE ``ldvrl-run --source`` dispatch over real sensors: which source a path or ``camera:N`` names.

It sits above the sources it picks (:mod:`ldvrl_runtime.io.rosbag`, :mod:`ldvrl_runtime.io.video`), which
share the rules of :mod:`ldvrl_runtime.io.sensor`; so the imports point one way: dispatch -> sources -> rules.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io import rosbag, video, zmq_camera
from ldvrl_runtime.io.sensor import check_channels

__all__ = ["open_sensor_source"]


def open_sensor_source(source: str, spec: FrameSpec, *, policy_kind: str, detector_name: str, detector_kind: str,
                       topics: dict[str, str | None] | None = None, episodes: int | None = None) -> Any | None:
    """THE dispatch of ``ldvrl-run --source`` over real sensors, by what ``source`` is.

    ``zmq:tcp://HOST:PORT`` (a camera published over ZeroMQ: ``io.zmq_camera``); ``camera:N`` (OpenCV device
    N); a ``.mcap`` / ``.db3`` file or a folder with ``metadata.yaml`` (ROS 2 bag);
    a video file (``io.video.VIDEO_SUFFIXES``); any other folder (images). The source is checked against the
    images the model and the detector read (:func:`~ldvrl_runtime.io.sensor.check_channels`) before a frame is read.

    Args:
        topics: bag topics the user named, by kind ("depth", "rgb"); refused for sources that are not bags.
        episodes: at most this many episodes (bags).

    Returns:
        The source, or None when ``source`` is none of these (a ``.npz`` recording or a registered name).

    Raises:
        ValueError: a path that does not exist, or any of the sources' own refusals.
    """
    named = {k: v for k, v in (topics or {}).items() if v}
    p = Path(source)
    src: Any
    if source.startswith(zmq_camera.SOURCE_PREFIX):  # a camera published over ZeroMQ (ldvrl-bench sim serve)
        check_channels(source, zmq_camera.ZmqCameraSource.channels, policy_kind, detector_name, detector_kind)
        return zmq_camera.ZmqCameraSource(source, spec, episodes=episodes)
    if source.startswith("camera:"):
        check_channels(source, ("rgb",), policy_kind, detector_name, detector_kind)
        src = video.open_camera(source, spec)
    elif rosbag.is_bag(p):
        src = rosbag.BagSource(p, spec, topics=named, episodes=episodes)
    elif p.suffix.lower() in video.VIDEO_SUFFIXES:
        src = video.VideoFileSource(p, spec)
    elif p.is_dir():
        src = video.ImageFolderSource(p, spec)
    elif p.suffix.lower() in video.IMAGE_SUFFIXES:
        raise ValueError(f"{p} is one image; give the folder that holds the image stream")
    elif not p.exists() and (p.suffix or "/" in source or os.sep in source):
        if p.suffix.lower() == ".npz":
            return None
        raise ValueError(f"source not found: {p} (--source takes a recording .npz, a ROS 2 bag or .mcap/.db3, "
                         f"a video, an image folder, camera:N, or an installed source name)")
    else:
        return None
    if named and not isinstance(src, rosbag.BagSource):
        flags = ", ".join(f"{rosbag.TOPIC_OPTIONS[k]} {v}" for k, v in named.items())
        raise ValueError(f"{flags}: topics belong to ROS 2 bags; {source} is not one")
    if not source.startswith("camera:"):
        check_channels(str(p), tuple(src.channels), policy_kind, detector_name, detector_kind)
    if isinstance(src, rosbag.BagSource):
        src.select((policy_kind, detector_kind))
    return src
