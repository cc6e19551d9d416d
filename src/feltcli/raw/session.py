"""A session's shared streams: one tactile bag and one robot log for every episode of a recording.

Touch-in-the-Wild records ONE tactile JSON bag per session for all its videos, and a robot log is
often one file per session too. A ``tactile.json|npz`` or ``robot.csv|npz`` at the raw folder's
root is used by every episode folder that has none of its own, cut to that episode's span by time.

The shared files are parsed ONCE per sync (a bag of a whole day must not be parsed per episode):
:meth:`SharedStreams.prepare` reads them with the same readers as an episode's own files
(:mod:`feltcli.raw.episode`) and saves the arrays as ``.npy`` files that every episode — in this
process or a worker process — maps read-only and cuts with a binary search (:meth:`cut_tactile`,
:meth:`cut_robot`). A cut covers an episode only with samples within the episode's frames: samples
of the session beyond them are neighbours, never coverage (docs/raw-format.md, "A session's shared
streams").

One bag may carry several grippers' pads: camera i's topics are ``topic:/camera{i}/tactile_input_left|right``
(``camera{i}_left`` … arrays in a ``tactile.npz``; :func:`feltcli.raw.episode.tactile_topics`), and a
further camera folder without its own tactile file is cut from them (:attr:`tactile_cameras`). The
robot log likewise: robot i's stream is the ``robot{i}_`` columns of a ``robot.csv`` (or arrays of a
``robot.npz``; :func:`feltcli.raw.episode.read_session_robot`), cut for a camera folder without its
own robot log (:attr:`robot_cameras`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from feltcli.base.errors import InputError
from feltcli.raw.episode import PadStream, RobotLog, TactileStreams, read_session_robot, read_session_tactile

SHARED_MARGIN_S = 1.0
"""A session's shared streams are cut to the episode's frame span widened by this much each side
(`felt latency` searches lags around the frames). Those outside samples never cover the episode:
it needs samples within its frames, and the gap rules
(``feltcli.sync.timeline.align_frames``) let an outside sample serve only as the partner of a
frame within the gap limit of it."""

TACTILE_FILES = ("tactile.json", "tactile.npz")
ROBOT_FILES = ("robot.csv", "robot.npz")
_TACTILE_ARRAYS = ("left_times", "left", "right_times", "right")
_ROBOT_ARRAYS = ("times", "eef_pos", "eef_rot_axis_angle", "gripper_width")


def _one_shared(raw_dir: Path, names: tuple[str, ...]) -> Path | None:
    present = [raw_dir / n for n in names if (raw_dir / n).is_file()]
    if len(present) > 1:
        raise InputError(f"has both {' and '.join(names)} at its root; keep one session stream", path=raw_dir)
    return present[0] if present else None


def shared_files(raw_dir: str | Path) -> tuple[Path | None, Path | None]:
    """The session's shared tactile and robot files at ``raw_dir``'s root (``None`` where absent)."""
    root = Path(raw_dir)
    return _one_shared(root, TACTILE_FILES), _one_shared(root, ROBOT_FILES)


def lacks_own_streams(episode_folder: Path) -> bool:
    """Whether an episode folder, or one of its camera folders (``camera1/`` …), has no tactile or
    no robot file of its own: it needs (or may take pads from) the session's."""
    folders = [episode_folder, *(f for f in episode_folder.glob("camera[1-9]") if f.is_dir())]
    return any(
        not any((folder / n).is_file() for n in names)
        for folder in folders
        for names in (TACTILE_FILES, ROBOT_FILES)
    )


def needs_shared_streams(raw_dir: str | Path, episode_folders: Iterable[Path]) -> bool:
    """Whether some of these episodes lack a stream of their own and ``raw_dir``'s root has shared
    files to give them: when :meth:`SharedStreams.prepare` is worth running."""
    return any(lacks_own_streams(folder) for folder in episode_folders) and any(shared_files(raw_dir))


@dataclass(frozen=True)
class SharedStreams:
    """Where the parsed arrays of a session's shared streams are (picklable: paths only)."""

    cache: Path
    tactile_source: Path | None
    robot_source: Path | None
    tactile_cameras: tuple[int, ...] = (0,)  # the cameras whose pads the bag carries (camera0 always)
    robot_cameras: tuple[int, ...] = (0,)  # the robots whose streams the log carries (robot0 always)

    @classmethod
    def prepare(cls, raw_dir: str | Path, cache: str | Path) -> SharedStreams | None:
        """Parse the shared files of ``raw_dir`` once into ``cache``; ``None`` when there are none.

        A broken shared file raises its :class:`InputError` here, before any episode is touched.
        """
        tactile_file, robot_file = shared_files(raw_dir)
        if tactile_file is None and robot_file is None:
            return None
        cache = Path(cache)
        cache.mkdir(parents=True, exist_ok=True)
        tactile_cameras: tuple[int, ...] = (0,)
        if tactile_file is not None:
            streams = read_session_tactile(tactile_file)
            tactile_cameras = tuple(streams)
            for camera, tactile in streams.items():
                what = "" if camera == 0 else f"camera{camera} "
                _check_increasing(tactile.left.times, tactile_file, f"{what}left pad times")
                _check_increasing(tactile.right.times, tactile_file, f"{what}right pad times")
                arrays = (tactile.left.times, tactile.left.values, tactile.right.times, tactile.right.values)
                for name, array in zip(_TACTILE_ARRAYS, arrays, strict=True):
                    np.save(cache / f"{_tactile_stream(camera)}_{name}.npy", array)
        robot_cameras: tuple[int, ...] = (0,)
        if robot_file is not None:
            logs = read_session_robot(robot_file)
            robot_cameras = tuple(logs)
            for camera, robot in logs.items():
                what = "" if camera == 0 else f"robot{camera} "
                _check_increasing(robot.times, robot_file, f"{what}timestamps")
                arrays = (robot.times, robot.eef_pos, robot.eef_rot_axis_angle, robot.gripper_width)
                for name, array in zip(_ROBOT_ARRAYS, arrays, strict=True):
                    np.save(cache / f"{_robot_stream(camera)}_{name}.npy", array)
        return cls(cache, tactile_file, robot_file, tactile_cameras, robot_cameras)

    def _load(self, stream: str, names: tuple[str, ...]) -> list[np.ndarray]:
        return [np.load(self.cache / f"{stream}_{name}.npy", mmap_mode="r") for name in names]

    def cut_tactile(
        self, first_s: float, last_s: float, *, margin_s: float = 0.0, camera: int = 0
    ) -> TactileStreams:
        """Camera ``camera``'s shared tactile samples received within ``margin_s`` of
        ``[first_s, last_s]`` (both pads), in memory.

        ``[first_s, last_s]`` is the episode's frame span in the bag's received time. Samples in the
        margins are real neighbours of the take, never its coverage: each pad needs a sample within
        the span itself, else :class:`InputError` naming the shared file.
        """
        assert self.tactile_source is not None and camera in self.tactile_cameras
        left_t, left_v, right_t, right_v = self._load(_tactile_stream(camera), _TACTILE_ARRAYS)
        whose = "" if camera == 0 else f"camera{camera} "
        pads = {}
        for side, times, values in (("left", left_t, left_v), ("right", right_t, right_v)):
            _check_covers(
                times,
                first_s,
                last_s,
                f"the session tactile bag has no {whose}{side}-pad sample",
                self.tactile_source,
            )
            lo, hi = _window(times, first_s - margin_s, last_s + margin_s)
            pads[side] = PadStream(np.array(times[lo:hi]), np.array(values[lo:hi]))
        return TactileStreams(**pads)

    def cut_robot(self, first_s: float, last_s: float, *, margin_s: float = 0.0, camera: int = 0) -> RobotLog:
        """Robot ``camera``'s shared samples received within ``margin_s`` of ``[first_s, last_s]``, in memory.

        ``[first_s, last_s]`` is the episode's frame span in the log's received time. No sample
        beyond the margins is added: a lone sample of another take, however far, must not "cover"
        this one with a line drawn to it. The log needs a sample within the span itself, else
        :class:`InputError` naming the shared file; holes between samples are the robot gap
        rule's (:func:`feltcli.sync.timeline.check_robot_holes`).
        """
        assert self.robot_source is not None and camera in self.robot_cameras
        times, pos, rot, width = self._load(_robot_stream(camera), _ROBOT_ARRAYS)
        whose = "" if camera == 0 else f"robot{camera} "
        _check_covers(
            times, first_s, last_s, f"the session robot log has no {whose}sample", self.robot_source
        )
        lo, hi = _window(times, first_s - margin_s, last_s + margin_s)
        return RobotLog(*(np.array(a[lo:hi]) for a in (times, pos, rot, width)))


def _tactile_stream(camera: int) -> str:
    """The cache files' prefix of camera ``camera``'s pads (camera0's as before: ``tactile``)."""
    return "tactile" if camera == 0 else f"tactile{camera}"


def _robot_stream(camera: int) -> str:
    """The cache files' prefix of robot ``camera``'s stream (robot0's as before: ``robot``)."""
    return f"robot{camera}" if camera else "robot"


def _window(times: np.ndarray, start_s: float, stop_s: float) -> tuple[int, int]:
    """The index range of the (increasing) ``times`` in ``[start_s, stop_s]``."""
    lo = int(np.searchsorted(times, start_s, side="left"))
    return lo, int(np.searchsorted(times, stop_s, side="right"))


def _check_covers(times: np.ndarray, first_s: float, last_s: float, missing: str, path: Path) -> None:
    """:class:`InputError` ``"<missing> between <first> and <last> s …"`` unless a sample lies in the span."""
    lo, hi = _window(times, first_s, last_s)
    if hi > lo:
        return
    nearest = []
    if lo > 0:
        nearest.append(f"{first_s - float(times[lo - 1]):.3f} s before")
    if lo < len(times):
        nearest.append(f"{float(times[lo]) - last_s:.3f} s after")
    near = f"its nearest samples are {' and '.join(nearest)} them; " if nearest else ""
    raise InputError(
        f"{missing} between {first_s:.3f} and {last_s:.3f} s, this episode's frames in its received "
        f"time ({near}it spans {_span(times)}): the session's stream does not cover this episode",
        path=path,
    )


def _check_increasing(times: np.ndarray, path: Path, what: str) -> None:
    """A shared stream is cut by binary search, so its times must increase (checked once, here)."""
    steps = np.diff(times)
    if len(steps) and not (steps > 0).all():
        i = int(np.flatnonzero(steps <= 0)[0])
        raise InputError(
            f"{what} do not increase at sample {i + 1} ({times[i + 1]:.6f} s after {times[i]:.6f} s): "
            "a session stream must be in time order",
            path=path,
        )


def _span(times: np.ndarray) -> str:
    return f"{float(times[0]):.3f}..{float(times[-1]):.3f} s" if len(times) else "no samples"
