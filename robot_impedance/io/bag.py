"""rosbag2-compatible MCAP bags: a writer for raw CDR messages and reading helpers.

This module is the public face; the code is in three parts, lowest first:
:mod:`~robot_impedance.io.bag_format` (constants, errors, message definitions, QoS,
completeness), :mod:`~robot_impedance.io.bag_reader` (reading through rosbags) and
:mod:`~robot_impedance.io.bag_writer` (the writer and :func:`recover_bag`).

Pure module (no rclpy): the recorder node hands it serialized bytes, the report
tool and the tests read bags back through rosbags.

A bag is a directory, exactly as rosbag2 (Jazzy) lays it out::

    <dir>/metadata.yaml        rosbag2 metadata, version 9, storage_identifier mcap
    <dir>/<dir name>_0.mcap    chunked MCAP, profile ros2, ros2msg schemas, cdr messages

The schemas are full message definitions: the ``.msg`` text of the type followed by
the text of every type it depends on, each behind a separator line of 80 ``=`` and a
``MSG: pkg/Type`` line, the concatenation rosbag2 and Foxglove expect.

Crash safety: the MCAP file is written without a user-space buffer, so every chunk
that the writer has completed is in the operating system's hands and survives
SIGKILL of the writing process. Such a bag lacks the MCAP summary and footer; the
readers here refuse it with a hint, and :func:`recover_bag` rewrites it, keeping
every message of every complete chunk.

Times are integer nanoseconds. Log time is the receive time (the recorder's node
clock, so sim time when use_sim_time is set); publish time is the publisher's
source timestamp when known, else the log time.
"""

from robot_impedance.io.bag_format import (
    COMPRESSIONS, DEFAULT_CHUNK_SIZE, BagError, BagExistsError, BagIncompleteError, bag_is_complete,
    message_definition, qos_profile_dict, type_hash)
from robot_impedance.io.bag_reader import (
    JointStateSeries, joint_state_series, read_bag, read_joint_states, topic_counts, topic_stamps, topic_types)
from robot_impedance.io.bag_writer import BagWriter, recover_bag

__all__ = [
    'BagError',
    'BagExistsError',
    'BagIncompleteError',
    'BagWriter',
    'COMPRESSIONS',
    'DEFAULT_CHUNK_SIZE',
    'JointStateSeries',
    'bag_is_complete',
    'joint_state_series',
    'message_definition',
    'qos_profile_dict',
    'read_bag',
    'read_joint_states',
    'recover_bag',
    'topic_counts',
    'topic_stamps',
    'topic_types',
    'type_hash',
]
