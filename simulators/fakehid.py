"""A fake hidapi: device objects with ``hid.device``'s methods over in-memory models; no HID stack.

``FakeHidBus`` holds the connected models; ``bus.factory`` makes objects that behave like
``hid.device()`` (``open(vid, pid, serial)``, ``read(max_length, timeout_ms)``, ``write``,
``close``), so ``capd.drivers.links.hid.HidLink`` runs against it unchanged. A model subclasses
``FakeHidModel``: it reacts to output reports in ``on_output`` and queues input reports with
``send``. ``unplug`` makes every later call fail the way hidapi does when a device is gone.
Nothing here starts a thread.
"""

from __future__ import annotations

import threading
from collections import deque


class FakeHidModel:
    """A HID device model: vendor, product, serial; output reports in, input reports out."""

    def __init__(self, vendor: int, product: int, serial: str | None = None, queue_limit: int = 1024) -> None:
        self.vendor = vendor
        self.product = product
        self.serial = serial
        self.plugged = True
        self.opened_by: object | None = None
        self.opens = 0
        self.dropped = 0  # input reports lost because nobody read them (a full OS buffer)
        self._changed = threading.Condition()
        self._queue: deque[bytes] = deque()
        self._queue_limit = queue_limit

    def on_output(self, report: bytes) -> None:
        """The host wrote one output report (report ID first); answer with ``send``."""

    def send(self, report: bytes) -> None:
        """Queue one input report (lost while unplugged or while nobody has the device open)."""
        with self._changed:
            if not self.plugged or self.opened_by is None:
                return
            if len(self._queue) >= self._queue_limit:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(bytes(report))
            self._changed.notify_all()

    def pending(self) -> int:
        """Input reports queued that the host has not read."""
        with self._changed:
            return len(self._queue)

    def unplug(self) -> None:
        with self._changed:
            self.plugged = False
            self.opened_by = None
            self._queue.clear()
            self._changed.notify_all()

    def plug(self) -> None:
        with self._changed:
            self.plugged = True

    def take(self, max_length: int, timeout_s: float) -> bytes | None:
        with self._changed:
            self._changed.wait_for(lambda: not self.plugged or bool(self._queue), timeout_s)
            if not self.plugged:
                raise OSError("read error")
            if not self._queue:
                return None
            return self._queue.popleft()[:max_length]


class FakeHidBus:
    """The connected fake HID devices; ``factory`` stands in for ``hid.device``."""

    def __init__(self, models: list[FakeHidModel] | None = None) -> None:
        self.models: list[FakeHidModel] = list(models or [])

    def add(self, model: FakeHidModel) -> FakeHidModel:
        self.models.append(model)
        return model

    def factory(self) -> FakeHidDevice:
        return FakeHidDevice(self)

    def find(self, vendor: int, product: int, serial: str | None) -> FakeHidModel | None:
        for model in self.models:
            same_ids = (model.vendor, model.product) == (vendor, product)
            if model.plugged and same_ids and serial in (None, model.serial):
                return model
        return None


class FakeHidDevice:
    """What ``hid.device()`` returns, over a ``FakeHidBus``."""

    def __init__(self, bus: FakeHidBus) -> None:
        self.bus = bus
        self.model: FakeHidModel | None = None

    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None) -> None:
        model = self.bus.find(vendor_id, product_id, serial_number)
        if model is None or model.opened_by is not None:
            raise OSError("open failed")
        model.opened_by = self
        model.opens += 1
        self.model = model

    def _require(self) -> FakeHidModel:
        model = self.model
        if model is None:
            raise ValueError("not open")
        if not model.plugged or model.opened_by is not self:
            raise OSError("read error")
        return model

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        model = self._require()
        data = model.take(max_length, timeout_ms / 1000 if timeout_ms else 3600.0)
        return [] if data is None else list(data)

    def write(self, buff: bytes) -> int:
        model = self._require()
        model.on_output(bytes(buff))
        return len(buff)

    def close(self) -> None:
        model, self.model = self.model, None
        if model is not None and model.opened_by is self:
            model.opened_by = None

    def get_serial_number_string(self) -> str:
        return (self._require().serial or "") if self.model else ""
