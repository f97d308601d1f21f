"""Frame clocks of an MVSEC build: which stamps become frames, and which depth sample each frame uses.

Two clocks (``docs/mvsec.md`` section 3):

- ``depth``: one frame per GT depth tick (``davis/left/depth_image_rect_ts``, 20 Hz, synced to the lidar
  scans); each tick takes the nearest camera image within half a depth period (25 ms) and is dropped
  without one. The frame time is the depth stamp (the image may be up to 25 ms away). Good when the
  camera is faster than the depth (DAVIS by day, about 45 Hz).
- ``image``: one frame per camera image inside the GT span, at the image's own stamp; each frame takes
  the nearest depth sample (depth image or lidar scan) within a tolerance (60 ms) and is dropped without
  one. The builder moves that depth to the image time through the GT pose. Needed when the camera is
  slower than the depth (DAVIS at night, about 10.5 Hz: the depth clock would drop about half the ticks
  and leave almost no gap-free window).

``auto`` takes ``image`` when the camera's median image rate is below 0.9x the depth rate, or for a
camera without depth images of its own (the VI-Sensor), else ``depth``. Seconds, Hz. Pure functions.
"""

from __future__ import annotations

from dataclasses import dataclass

from selfodom_data.clocks import (  # noqa: F401 - re-exported: the MVSEC builder's names
    images_in_span,
    median_period_s,
    median_rate_hz,
    nearest_within,
    window_max_gap,
)

CLOCKS = ("auto", "image", "depth")
AUTO_IMAGE_BELOW = 0.9  # auto: image clock when image rate < AUTO_IMAGE_BELOW x depth rate


@dataclass(frozen=True)
class ClockChoice:
    """The clock a build uses (``image`` or ``depth``) and why (one line, for the summary and the log)."""

    clock: str
    reason: str


def choose_clock(
    requested: str,
    image_rate_hz: float | None,
    depth_rate_hz: float | None,
    *,
    threshold: float = AUTO_IMAGE_BELOW,
    has_depth_images: bool = True,
) -> ClockChoice:
    """Resolve ``requested`` (``auto``, ``image`` or ``depth``) to the clock a build uses.

    ``auto``: ``image`` when the camera's median image rate is below ``threshold`` x the depth rate, or
    when the camera has no depth images of its own (``has_depth_images=False``: its depth always comes
    from lidar scans projected at each image's time, so the image clock costs nothing and keeps image,
    pose and IMU on the image stamp); else ``depth``.
    """
    if requested not in CLOCKS:
        raise ValueError(f"clock must be one of {CLOCKS}, got {requested!r}")
    if requested != "auto":
        return ClockChoice(requested, f"--clock {requested}")
    if not has_depth_images:
        return ClockChoice("image", "auto: the camera has no depth images (depth from velodyne/scans)")
    if image_rate_hz is None or depth_rate_hz is None:
        return ClockChoice("depth", "auto: fewer than two images or depth frames (rate unknown)")
    if image_rate_hz < threshold * depth_rate_hz:
        return ClockChoice(
            "image",
            f"auto: image rate {image_rate_hz:.1f} Hz < {threshold:g} x depth rate {depth_rate_hz:.1f} Hz",
        )
    return ClockChoice(
        "depth",
        f"auto: image rate {image_rate_hz:.1f} Hz >= {threshold:g} x depth rate {depth_rate_hz:.1f} Hz",
    )


def few_windows_cause(
    *,
    frames: int,
    windows: int,
    window_length: int,
    clock: str,
    candidates: int,
    dropped: dict[str, int],
    gaps: int,
    image_rate_hz: float | None,
    depth_rate_hz: float | None,
    min_fraction: float = 0.1,
) -> str | None:
    """A one-line warning when ``windows < min_fraction x frames`` naming the likely cause, else None.

    Causes, in order: the depth clock with a camera slower than the depth (most depth ticks have no image
    within half a period), frames dropped for a reason (``dropped``: no_image, no_depth, no_pose), gaps
    in the kept frames (``gaps``: steps that no window may span), fewer frames than the window length.
    """
    if frames > 0 and windows >= min_fraction * frames:
        return None
    pct = 100.0 * windows / frames if frames else 0.0
    head = f"{windows} windows from {frames} frames ({pct:.1f} % < {100 * min_fraction:.0f} %)"
    causes = []
    n_drop = sum(dropped.values())
    if clock == "depth" and image_rate_hz and depth_rate_hz and image_rate_hz < depth_rate_hz:
        causes.append(
            f"clock depth with images at {image_rate_hz:.1f} Hz slower than the depth at "
            f"{depth_rate_hz:.1f} Hz: {dropped.get('no_image', 0)} of {candidates} depth ticks have no "
            f"image within half a period; use --clock image (or auto)"
        )
    elif n_drop:
        parts = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in dropped.items() if v)
        causes.append(f"{n_drop} of {candidates} {clock}-clock frames dropped ({parts})")
    if gaps:
        causes.append(f"{gaps} gaps between kept frames split them into runs shorter than {window_length}")
    if frames < window_length:
        causes.append(f"fewer frames than the window length {window_length}")
    return head + ": " + ("; ".join(causes) if causes else "no single cause found")
