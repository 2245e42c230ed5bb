"""The message types of an exported recording: ROS 2 message definitions (as ``ros2msg``
text, the form MCAP files carry them in) and the JSON channels' schemas.

The ROS 2 definitions are the standard ones (``sensor_msgs``, ``std_msgs``,
``geometry_msgs``, ``builtin_interfaces``) and Foxglove's ``foxglove_msgs``
``ImageAnnotations``, written out with their dependencies so that a file needs no ROS
installation to be read: each dependency follows a separator line and ``MSG: pkg/Type``.
"""

from __future__ import annotations

SEPARATOR = "=" * 80
#: JPEG quality of the images in an MCAP file (OpenCV's scale, 1-100): about 40 kB a
#: 512x512 twin frame, within 3 grey levels of the PNG on average (tests/test_export.py).
DEFAULT_JPEG_QUALITY = 90

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_COLOR = "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n"
_POINT2 = "float64 x\nfloat64 y\n"


def _msgdef(main: str, deps: dict[str, str]) -> str:
    return main + "".join(f"{SEPARATOR}\nMSG: {name}\n{text}" for name, text in deps.items())


COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
IMAGE_ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"

#: ROS 2 type name -> its definition with dependencies.
ROS2: dict[str, str] = {
    COMPRESSED_IMAGE: _msgdef("std_msgs/Header header\nstring format\nuint8[] data\n",
                              {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME}),
    JOINT_STATE: _msgdef("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
                         {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME}),
    STRING: "string data\n",
    POINT_STAMPED: _msgdef("std_msgs/Header header\ngeometry_msgs/Point point\n",
                           {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
                            "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n"}),
    IMAGE_ANNOTATIONS: _msgdef(
        "foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\n"
        "foxglove_msgs/TextAnnotation[] texts\n",
        {
            "foxglove_msgs/CircleAnnotation": "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\n"
                                              "float64 diameter\nfloat64 thickness\nfoxglove_msgs/Color fill_color\n"
                                              "foxglove_msgs/Color outline_color\n",
            "foxglove_msgs/PointsAnnotation": "builtin_interfaces/Time timestamp\nuint8 UNKNOWN=0\nuint8 POINTS=1\n"
                                              "uint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\nuint8 LINE_LIST=4\nuint8 type\n"
                                              "foxglove_msgs/Point2[] points\nfoxglove_msgs/Color outline_color\n"
                                              "foxglove_msgs/Color[] outline_colors\nfoxglove_msgs/Color fill_color\n"
                                              "float64 thickness\n",
            "foxglove_msgs/TextAnnotation": "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\n"
                                            "string text\nfloat64 font_size\nfoxglove_msgs/Color text_color\n"
                                            "foxglove_msgs/Color background_color\n",
            "foxglove_msgs/Point2": _POINT2,
            "foxglove_msgs/Color": _COLOR,
            "builtin_interfaces/Time": _TIME,
        }),
}

#: JSON channels: schema name -> a short description (the JSON schema's title). Their
#: messages are objects whose keys docs/recordings.md lists.
JSON: dict[str, str] = {
    "rvm2/Detections": "both targets in both cameras: position, 1-sigma uncertainty, detection kind",
    "rvm2/TruthImagePoints": "the twin's exact image points of the marker and the object",
    "rvm2/MemoryEvent": "the memory's recall (before the approach) and learn (after the grasp) of one trial",
    "rvm2/TrialRecord": "one trial's record as the campaign journal holds it",
    "rvm2/Learning": "the appearance learning before a strategy's first trial",
    "rvm2/SerialEvent": "a session log's event record (open, close, timeout ...)",
    "rvm2/CampaignConfig": "the campaign's configuration (journal header)",
    "rvm2/Grasp": "one recorded grasp's strategy, trial, outcome and approach goal",
}


def json_schema(name: str) -> dict:
    """The JSON schema of JSON channel ``name`` (an object; keys are documented, not fixed)."""
    return {"$schema": "http://json-schema.org/draft-07/schema#", "title": name, "description": JSON[name], "type": "object"}
