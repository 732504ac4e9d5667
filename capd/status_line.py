"""The one-line live status of a running rig, from ``Pipeline.status()``, fitted to a width; no I/O.

Parts are joined by `` | `` in order of what an operator must see first: each device and its
counters, frames in and out with the rate, latency, errors, channels the rig does not list, and
the outputs that need attention. When the line is wider than the terminal it is shortened first
(devices by name and state only, frames sent only, latency without its legend) and then cut with
an ellipsis, so it is redrawn in place instead of wrapping and scrolling.
"""

from __future__ import annotations

from typing import Any

SEPARATOR = " | "


def _device_text(device: dict[str, Any], *, short: bool = False) -> str:
    text = f"{device['name']} {device['state']}"
    if short:
        return text
    text += f" {device['records']} rec"
    counters = [
        f"{label} {device[key]}"
        for key, label in (
            ("resyncs", "resyncs"),
            ("duplicates", "dups"),
            ("reopens", "reopens"),
            ("device_errors", "unit errors"),
        )
        if device.get(key)
    ]
    if counters:
        text += f" ({', '.join(counters)})"
    if device["state"] != "streaming" and device["last_error"]:
        text += f": {device['last_error']}"
    return text


def _output_texts(outputs: list[dict[str, Any]]) -> list[str]:
    """Only what a person must see: a take being recorded, and outputs in trouble."""
    texts = []
    for output in outputs:
        if output.get("kind") == "take":
            if output.get("recording") or output.get("error"):
                text = f"take {output['frames']} frames"
                if output.get("dropped"):
                    text += f", {output['dropped']} DROPPED"
                if output.get("error"):
                    text += f": {output['error']}"
                texts.append(text)
            continue
        troubled = [
            f"{name} {c['state']}" for name, c in output.get("destinations", {}).items() if c.get("state", "ok") != "ok"
        ]
        if troubled:
            texts.append(f"{output.get('name', output.get('kind'))}: {', '.join(troubled)}")
    return texts


def _rig_texts(status: dict[str, Any], *, short: bool = False) -> list[str]:
    latency = status["latency_ms"]
    latency_text = (
        f"latency {latency['median']:.2f}/{latency['p99']:.2f} ms" + ("" if short else " (median/p99)")
        if latency
        else "latency -"
    )
    frames_in, frames_out = status["frames_in"], status["frames_out"]
    # Short: frames sent only (in and out differ by the frame in flight, or by frames lost to an error).
    counts = f"frames {frames_out}" if short else f"frames in {frames_in} out {frames_out}"
    errors = status["output_errors"] + sum(
        c["errors"] for o in status["outputs"] for c in o.get("destinations", {}).values()
    )
    texts = [f"{counts} {status['rate_hz']:.1f} Hz", latency_text, f"errors {errors}"]
    if status.get("unknown_channels"):
        texts.append(f"unknown {'ch' if short else 'channels'} {status['unknown_channels']}")
    return texts + _output_texts(status["outputs"])


def status_line(status: dict[str, Any], width: int | None = None) -> str:
    """The live status as one line, at most ``width`` characters when given."""
    line = SEPARATOR.join([_device_text(d) for d in status["devices"]] + _rig_texts(status))
    if width is None or len(line) <= width:
        return line
    line = SEPARATOR.join([_device_text(d, short=True) for d in status["devices"]] + _rig_texts(status, short=True))
    if len(line) <= width:
        return line
    return line[: max(width - 1, 0)] + "…"
