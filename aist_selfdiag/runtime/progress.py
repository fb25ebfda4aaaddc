"""Progress of a run over simulated time, on the terminal or as plain lines in a log.

Shared by the live and the replay run; it knows nothing of ROS or of the session.
"""

from __future__ import annotations

import sys
import time


class Progress:
    """Progress over simulated time with the phase and the real-time factor.

    On a terminal a tqdm bar; otherwise (a log file, a pipe) one plain line each time the
    run passes another tenth of its simulated time, e.g.
    'run_all.py: 30% 3600/12000 sim s, phase hold, RTF 117x, 30.8 wall s'.
    """

    def __init__(self, total_s: float, enabled: bool, t0_s: float = 0.0, stream=None):
        self.t0 = time.monotonic()
        self.offset = t0_s
        self.total = max(float(total_s), 1e-9)
        self.stream = sys.stderr if stream is None else stream
        self.bar = None
        self.plain = False
        self.tenths = 0  # tenths of the total already written (plain lines)
        if enabled and _is_terminal(self.stream):
            from tqdm import tqdm

            self.bar = tqdm(total=round(total_s), unit='sim s', dynamic_ncols=True,
                            file=self.stream, bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} '
                            'sim s [{elapsed}<{remaining}{postfix}]')
        else:
            self.plain = enabled
        self.last = 0.0

    def update(self, sim_time: float, phase: str) -> None:
        done = sim_time - self.offset
        if not (self.bar or self.plain) or done <= self.last:
            return
        wall = time.monotonic() - self.t0
        rtf = done / max(wall, 1e-9)
        if self.bar is not None:
            self.bar.update(done - self.last)
            self.bar.set_postfix_str(f'{phase}, RTF {rtf:.0f}x', refresh=False)
        else:
            tenths = min(10, int(done / self.total * 10 * (1 + 1e-12)))
            if tenths > self.tenths:
                self.tenths = tenths
                self.stream.write(f'run_all.py: {tenths * 10}% {done:.0f}/{self.total:.0f} '
                                  f'sim s, phase {phase}, RTF {rtf:.0f}x, {wall:.1f} wall s\n')
                self.stream.flush()
        self.last = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.plain = False


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or closed
        return False
