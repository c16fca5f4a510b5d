"""``python -m mjtrack.record.render_worker TICK_FD FRAME_FD``: one video render worker
(started by :class:`mjtrack.record.video.VideoPipeline`; not for direct use)."""

import sys

from .video import worker_main

if __name__ == "__main__":
    worker_main(sys.argv[1:])
