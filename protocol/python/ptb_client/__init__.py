"""Python client of the ptbd powertrain test-bed protocol (docs/protocol.md).

- :mod:`ptb_client.messages`: encode and decode every message (layouts from the IDL);
- :mod:`ptb_client.keys`: the key expressions;
- :mod:`ptb_client.client`: a Zenoh session, subscriptions, the ``ptbd serve`` API;
- ``python -m ptb_client.example_bed``: a minimal lock-step bed to start a bed adapter from.
"""

from .client import Client, NoAnswer, Refused, session_config
from .messages import DecodeError, decode, encode, payload_size

__all__ = ["Client", "NoAnswer", "Refused", "session_config", "DecodeError", "decode", "encode", "payload_size"]
