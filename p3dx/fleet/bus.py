"""The Zenoh shell of the fleet: one session on one fleet's key expressions. Zenoh is
imported only when a bus is opened."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from typing import Any

from p3dx.fleet.config import BusConfig, zenoh_config
from p3dx.fleet.messages import alive_key, robot_of_key

# ---------------------------------------------------------------------------------------------
# The Zenoh shell


Handler = Callable[[bytes, str, float], None]


class Bus:
    """A Zenoh session on one fleet's key expressions.

    Callbacks run in Zenoh's threads with ``(payload bytes, key, wall time of arrival)``;
    keep them short. Publishing is thread-safe.
    """

    def __init__(self, fleet: str, config: BusConfig, zenoh: Any = None) -> None:
        if zenoh is None:
            import zenoh  # the 'fleet' extra; CLI paths check it with p3dx.tools.extras first
        self._z = zenoh
        self.fleet = fleet
        self.config = config
        conf = zenoh_config(config, fleet)  # refuses exposure without security
        if config.security is not None:
            # Zenoh reports its TLS and access-control decisions only in its own log:
            # RUST_LOG=... (see p3dx.fleet.security.ACL_TRACE) shows them on stderr.
            zenoh.try_init_log_from_env()
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self._entities: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._closed = False
        #: a partition, for tests on one computer: nothing sent or received while set
        self.cut = False

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            if self._closed or self.cut:
                return
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self.session.declare_publisher(key)
        try:
            pub.put(payload)
        except Exception:
            if self._closed:
                return  # closing under a publishing thread: nothing to deliver any more
            raise

    def subscribe(self, key: str, handler: Handler) -> Any:
        def on_sample(sample: Any) -> None:
            if not self.cut:
                handler(sample.payload.to_bytes(), str(sample.key_expr), time.time())

        sub = self.session.declare_subscriber(key, on_sample)
        self._entities.append(sub)
        return sub

    def unsubscribe(self, sub: Any) -> None:
        if sub in self._entities:
            self._entities.remove(sub)
            sub.undeclare()

    def declare_alive(self, robot: str) -> Any:
        token = self.session.liveliness().declare_token(alive_key(self.fleet, robot))
        self._entities.append(token)
        return token

    def watch_alive(self, robot: str, handler: Callable[[str, bool], None]) -> Any:
        """``handler(robot, alive)`` when ``robot``'s token appears or goes ('*': any)."""
        put = self._z.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            name = robot_of_key(str(sample.key_expr))
            if name is not None and not self.cut:
                handler(name, sample.kind == put)

        sub = self.session.liveliness().declare_subscriber(
            alive_key(self.fleet, robot), on_sample, history=True)
        self._entities.append(sub)
        return sub

    def watch_links(self, handler: Callable[[str | None, str, bool], None]) -> Any:
        """``handler(common name, remote endpoint, up)`` for each link to this session as it
        comes up or goes (and those up already): who is connected, by certificate."""
        def on_event(event: Any) -> None:
            link = event.link
            handler(link.auth_identifier, str(link.dst), event.kind == self._z.SampleKind.PUT)

        listener = self.session.info.declare_link_events_listener(on_event, history=True)
        self._entities.append(listener)
        return listener

    def alive(self, timeout: float = 1.0) -> set[str]:
        """The robots whose daemons hold a liveliness token now."""
        names = set()
        for reply in self.session.liveliness().get(alive_key(self.fleet, "*"), timeout=timeout):
            ok = getattr(reply, "ok", None)
            if ok is not None:
                name = robot_of_key(str(ok.key_expr))
                if name:
                    names.add(name)
        return names

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities = self._entities + list(self._publishers.values())
            self._entities, self._publishers = [], {}
        for e in reversed(entities):
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001 - closing: the session goes anyway
                pass
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
