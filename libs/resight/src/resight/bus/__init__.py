"""The resight bus: Zenoh session settings, keys, protobuf codec, channels and typed endpoints."""

from resight.bus import keys
from resight.bus.channels import FifoChannel, RingChannel
from resight.bus.codec import DecodeError, decode, encode
from resight.bus.node import NobodyAnswers, Node, Publisher, RequestError

__all__ = [
    "DecodeError",
    "FifoChannel",
    "NobodyAnswers",
    "Node",
    "Publisher",
    "RequestError",
    "RingChannel",
    "decode",
    "encode",
    "keys",
]
