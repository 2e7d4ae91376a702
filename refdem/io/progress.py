"""A small progress bar on stderr with particle-steps per second (no dependency).

It appears only after ``delay`` seconds, so short runs stay quiet. On a terminal it
redraws one line; otherwise (logs, CI) it prints a line at every 10 %.
"""

from __future__ import annotations

import sys
import time


class ProgressBar:
    def __init__(self, total: int, particles: int, label: str = "run", delay: float = 2.0, stream=None):
        self.total = max(int(total), 1)
        self.particles = particles
        self.label = label
        self.delay = delay
        self.stream = sys.stderr if stream is None else stream
        self.start = time.perf_counter()
        self.last_draw = 0.0
        self.last_decile = -1
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.shown = False
        self.done = 0
        self.elapsed = 0.0

    def rate(self, done=None):
        """Particle-steps per second so far (or for ``done`` steps)."""
        done = self.done if done is None else done
        return done * self.particles / self.elapsed if self.elapsed > 0 else 0.0

    def __call__(self, done: int, total: int | None = None):
        now = time.perf_counter()
        self.done, self.elapsed = done, now - self.start
        elapsed = now - self.start
        if elapsed < self.delay and not self.shown:
            return  # short runs stay quiet, even when they finish
        if self.tty:
            if now - self.last_draw < 0.25 and done < self.total:
                return
            self.last_draw = now
            self._draw(done, elapsed, end="\n" if done >= self.total else "\r")
        else:
            decile = (10 * done) // self.total
            if decile != self.last_decile:
                self.last_decile = decile
                self._draw(done, elapsed, end="\n")
        self.shown = True

    def _draw(self, done, elapsed, end):
        fraction = done / self.total
        width = 30
        bar = "#" * int(width * fraction) + "-" * (width - int(width * fraction))
        # the first steps carry the start-up (a first compile of the kernels): no estimate before 1 %
        left = f"{elapsed * (1 - fraction) / fraction:5.0f} s left" if fraction >= 0.01 else "estimating time left"
        self.stream.write(
            f"{self.label} [{bar}] {100 * fraction:5.1f}% {done}/{self.total} "
            f"{self.rate(done) / 1e6:6.2f} M particle-steps/s, {left}{end}"
        )
        self.stream.flush()
