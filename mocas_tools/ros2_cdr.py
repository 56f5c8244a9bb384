"""CDR encoding of the std_msgs payloads the biosensor bags carry, in bulk.

ROS2 serialises a message as a 4-byte encapsulation header followed by the
fields in XCDR1 little-endian layout, aligned relative to the end of the
header. The three types the recordings use are all 4-byte aligned with no
padding, so a whole topic's payloads are one numpy structured array and
encoding N messages is one vectorised copy, not N calls into a per-message
serialiser (mcap_ros2's encoder costs tens of microseconds a message; the
`mocas` preset has millions). The decoder side lives in mocas_tools.decode.

Layouts (after the header ``00 01 00 00``, CDR little endian):

- ``std_msgs/msg/Float32``: float32 data                               (8 bytes)
- ``std_msgs/msg/Float32MultiArray``: uint32 len(layout.dim) = 0,
  uint32 layout.data_offset = 0, uint32 len(data) = n, float32[n]      (16 + 4n bytes)
- ``std_msgs/msg/Empty``: uint8 structure_needs_at_least_one_member    (5 bytes)
"""

from __future__ import annotations

import numpy as np

CDR_LE_HEADER = b"\x00\x01\x00\x00"

FLOAT32 = "std_msgs/msg/Float32"
FLOAT32_MULTI_ARRAY = "std_msgs/msg/Float32MultiArray"
EMPTY = "std_msgs/msg/Empty"

# The .msg definitions as ROS2 embeds them in an MCAP schema record
# (encoding "ros2msg"): the message's own text, then each dependency after a
# line of 80 '=' and a "MSG: pkg/Type" line, as rosbag2's mcap storage plugin writes.
_SEPARATOR = "=" * 80
MSG_DEFINITIONS: dict[str, str] = {
    FLOAT32: "float32 data\n",
    EMPTY: "",
    FLOAT32_MULTI_ARRAY: (
        "# Please look at the MultiArrayLayout message definition for\n"
        "# documentation on all multiarrays.\n"
        "\n"
        "MultiArrayLayout  layout        # specification of data layout\n"
        "float32[]         data          # array of data\n"
        f"\n{_SEPARATOR}\n"
        "MSG: std_msgs/MultiArrayLayout\n"
        "MultiArrayDimension[] dim # Array of dimension properties\n"
        "uint32 data_offset        # padding elements at front of data\n"
        f"\n{_SEPARATOR}\n"
        "MSG: std_msgs/MultiArrayDimension\n"
        "string label   # label of given dimension\n"
        "uint32 size    # size of given dimension (in type units)\n"
        "uint32 stride  # stride of given dimension\n"
    ),
}

_HEADER_WORD = np.frombuffer(CDR_LE_HEADER, dtype="<u4")[0]


def float32_encode(values: np.ndarray) -> np.ndarray:
    """Payloads of std_msgs/Float32 for each value: an (N, 8) uint8 array."""
    values = np.asarray(values, dtype="<f4").reshape(-1)
    records = np.empty(values.shape[0], dtype=[("header", "<u4"), ("data", "<f4")])
    records["header"] = _HEADER_WORD
    records["data"] = values
    return records.view(np.uint8).reshape(values.shape[0], 8)


def float32_multi_array_encode(rows: np.ndarray) -> np.ndarray:
    """Payloads of std_msgs/Float32MultiArray, one per row of an (N, n) array,
    with an empty layout (as the biosensor nodes publish): an (N, 16 + 4n) uint8 array."""
    rows = np.asarray(rows, dtype="<f4")
    if rows.ndim != 2:
        raise ValueError(f"expected an (N, n) array of rows, got shape {rows.shape}")
    count, width = rows.shape
    records = np.empty(count, dtype=[("header", "<u4"), ("dim_count", "<u4"),
                                     ("data_offset", "<u4"), ("data_count", "<u4"),
                                     ("data", "<f4", (width,))])
    records["header"] = _HEADER_WORD
    records["dim_count"] = 0
    records["data_offset"] = 0
    records["data_count"] = width
    records["data"] = rows
    return records.view(np.uint8).reshape(count, 16 + 4 * width)


def empty_encode(count: int) -> np.ndarray:
    """Payloads of std_msgs/Empty: an (N, 5) uint8 array (header plus the one
    placeholder byte rosidl gives an empty struct)."""
    payloads = np.zeros((count, 5), dtype=np.uint8)
    payloads[:, :4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    return payloads
