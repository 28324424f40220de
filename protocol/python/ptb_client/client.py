"""A Zenoh session to the ptbd key space: subscriptions to the data streams and the control and
status API of ``ptbd serve`` (docs/protocol.md sections 2 and 8)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional

import zenoh

from . import keys
from .messages import DecodeError, decode

#: The daemon's default endpoint.
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: States in which a run is over.
ENDED = ("FINISHED", "STOPPED", "FAULTED")


class NoAnswer(RuntimeError):
    """No daemon answered a query in time."""


class Refused(RuntimeError):
    """The daemon refused a query before reading it (too large, or its queue full: "busy");
    the message is its error reply (docs/protocol.md section 8)."""


#: The largest message a session receives, bytes: ptb_zenoh::MAX_MESSAGE_SIZE_BYTES
#: (protocol/zenoh/src/limits.rs, where the figure is derived).
MAX_MESSAGE_SIZE_BYTES = 1 << 20


def session_config(
    connect: Optional[Iterable[str]] = None,
    listen: Optional[Iterable[str]] = None,
    config_file: Optional[Path] = None,
) -> zenoh.Config:
    """As ptbd opens its sessions: a Zenoh JSON5 file (configs/zenoh/) with the endpoints given
    over it, or a peer without multicast scouting on the endpoints (default: the daemon's);
    either way receiving no message over :data:`MAX_MESSAGE_SIZE_BYTES`."""
    if config_file is not None:
        config = zenoh.Config.from_file(str(config_file))
    else:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        if connect is None and listen is None:
            connect = [DEFAULT_CONNECT]
    if connect is not None:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_SIZE_BYTES))
    return config


class Client:
    """One session: subscribe to messages, ask the daemons' services."""

    def __init__(
        self,
        connect: Optional[Iterable[str]] = None,
        config_file: Optional[Path] = None,
        reply_timeout_s: float = 5.0,
    ):
        self.session = zenoh.open(session_config(connect=connect, config_file=config_file))
        self.reply_timeout_s = reply_timeout_s
        self._subscribers: List[Any] = []
        #: Payloads that did not decode, per message type.
        self.rejected: Dict[str, int] = {}

    def close(self) -> None:
        """Ends the session."""
        self._subscribers.clear()
        self.session.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()

    def subscribe(self, bed_id: str, message: str, callback: Callable[[str, Dict[str, Any]], None]):
        """Calls ``callback(bed_id, message)`` with each decoded ``message`` of ``bed_id``
        (``*``: every bed); payloads that do not decode are counted in :attr:`rejected`."""

        def on_sample(sample: zenoh.Sample) -> None:
            bed = str(sample.key_expr).split("/")[2]
            try:
                value = decode(message, sample.payload.to_bytes())
            except DecodeError:
                self.rejected[message] = self.rejected.get(message, 0) + 1
                return
            callback(bed, value)

        subscriber = self.session.declare_subscriber(keys.key(bed_id, message), on_sample)
        self._subscribers.append(subscriber)
        return subscriber

    def ask(self, key: str, payload: str) -> Optional[Dict[str, Any]]:
        """The first reply to a query on ``key``, parsed as JSON; ``None`` when none came;
        :class:`Refused` for an error reply."""
        replies = self.session.get(key, payload=payload, timeout=self.reply_timeout_s)
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
            raise Refused(f"{key} refused the query: {reply.err.payload.to_string()}")
        return None

    def status(self, bed_id: str) -> Dict[str, Any]:
        """The service's status reply (status-reply.schema.json)."""
        reply = self.ask(keys.daemon_status(bed_id), "{}")
        if reply is None:
            raise NoAnswer(f"no daemon for bed `{bed_id}` answered the status query")
        return reply

    def control(self, bed_id: str, command: str, **fields: Any) -> Dict[str, Any]:
        """Sends ``{"command": command, **fields}``; the reply (control-reply.schema.json), whose
        ``ok`` says whether it was carried out."""
        request = json.dumps({"command": command, **fields})
        reply = self.ask(keys.daemon_control(bed_id), request)
        if reply is None:
            raise NoAnswer(f"no daemon for bed `{bed_id}` answered `{command}`")
        return reply

    def load(self, bed_id: str, config_toml: str, source: str = "python") -> Dict[str, Any]:
        """``load`` with the text of a test configuration."""
        return self.control(bed_id, "load", config_toml=config_toml, source=source)

    def wait(self, bed_id: str, states: Iterable[str] = ENDED, timeout_s: float = 3600.0,
             poll_s: float = 0.2) -> Dict[str, Any]:
        """Polls the status until its state is one of ``states``; the status."""
        wanted = tuple(states)
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status(bed_id)
            if status["state"] in wanted:
                return status
            if time.monotonic() > deadline:
                raise TimeoutError(f"bed `{bed_id}` not in {wanted} after {timeout_s} s: {status}")
            time.sleep(poll_s)

    def alive(self, key: str, timeout_s: float = 1.0) -> bool:
        """Whether a liveliness token on ``key`` is alive."""
        replies = self.session.liveliness().get(key, timeout=timeout_s)
        return any(reply.ok is not None for reply in replies)
