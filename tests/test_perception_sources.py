"""Frame sources: folders of images, video files, cameras that are not there, and bad paths."""
import cv2
import numpy as np
import pytest

from perception_support import astronaut_bgr
from seagr.perception import SourceError, open_source, read_image
from seagr.perception.sources import CameraSource, ImageFolderSource, VideoSource


def _frames(n):
    """n distinguishable 640x480 frames: the astronaut shifted, with the frame number drawn in."""
    base = cv2.resize(astronaut_bgr(), (640, 480))
    out = []
    for i in range(n):
        f = np.roll(base, 8 * i, axis=1)
        cv2.putText(f, str(i), (20, 60), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 4)
        out.append(f)
    return out


def test_folder_in_name_order_skipping_unreadable_images(tmp_path):
    frames = _frames(3)
    for i, f in enumerate(frames):
        assert cv2.imwrite(str(tmp_path / f"frame_{i:02d}.png"), f)
    (tmp_path / "frame_01b.jpg").write_bytes(b"not a jpeg at all")
    (tmp_path / "notes.txt").write_text("ignored: not an image suffix")
    cv2.imwrite(str(tmp_path / "gray_09.png"), cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY))
    with open_source(str(tmp_path)) as source:
        assert isinstance(source, ImageFolderSource)
        got = list(source)
    assert len(got) == 4
    for f, expected in zip(got[:3], frames):
        assert np.array_equal(f, expected)
    assert got[3].shape == (480, 640, 3)  # grayscale files come out BGR too
    assert len(source.skipped) == 1 and "frame_01b.jpg" in source.skipped[0]


def test_empty_folder_is_an_error(tmp_path):
    (tmp_path / "readme.txt").write_text("no images")
    with pytest.raises(SourceError, match="no images"):
        open_source(tmp_path)


def test_video_file_round_trip(tmp_path):
    path = tmp_path / "visitor.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15, (640, 480))
    assert writer.isOpened()
    frames = _frames(12)
    for f in frames:
        writer.write(f)
    writer.release()
    with open_source(str(path)) as source:
        assert isinstance(source, VideoSource)
        got = list(source)
    assert len(got) == 12
    for f, expected in zip(got, frames):
        assert f.shape == (480, 640, 3)
        assert np.abs(f.astype(int) - expected.astype(int)).mean() < 6  # MJPG is lossy
    assert list(source) == []  # closed: no more frames, no crash


def test_single_image_file(tmp_path):
    path = tmp_path / "astronaut.jpg"
    cv2.imwrite(str(path), astronaut_bgr())
    frames = list(open_source(str(path)))
    assert len(frames) == 1 and frames[0].shape == (512, 512, 3)


def test_a_camera_that_is_not_there_is_a_clear_error():
    with pytest.raises(SourceError, match=r"camera 97 could not be opened.*/dev/video97"):
        open_source(97)
    with pytest.raises(SourceError, match="camera 98 could not be opened"):
        open_source("98")
    with pytest.raises(SourceError):
        CameraSource(99)


@pytest.mark.parametrize("spec, message", [("/no/such/path.avi", "no such camera, video file or folder"),
                                           ("", "empty image source"), (True, "not an image source")])
def test_bad_specs(spec, message):
    with pytest.raises(SourceError, match=message):
        open_source(spec)


def test_a_file_that_is_not_a_video(tmp_path):
    path = tmp_path / "clip.avi"
    path.write_bytes(b"\x00" * 2048)
    with pytest.raises(SourceError, match="not a video"):
        open_source(str(path))


def test_read_image_errors_name_the_file(tmp_path):
    with pytest.raises(SourceError, match="missing.png: no such file"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(SourceError, match="empty.png: not an image"):
        read_image(tmp_path / "empty.png")
    with pytest.raises(SourceError, match="is a directory, not an image file"):
        read_image(tmp_path)
    import os
    os.mkfifo(tmp_path / "pipe.png")  # nobody writes to it: reading it would wait for good
    with pytest.raises(SourceError, match="pipe.png: is a FIFO, not a regular file"):
        read_image(tmp_path / "pipe.png")


def test_a_source_that_goes_away_is_reopened_with_backoff_and_messages(tmp_path):
    import threading
    from seagr.perception.sources import ReopeningSource
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    away = tmp_path / "unplugged.avi"
    messages: list[str] = []
    # A capture on a real file stands in for the camera: at its end it "goes away", and opening it
    # fails while the file is moved aside (unplugged), and works again once it is back.
    source = ReopeningSource(lambda: cv2.VideoCapture(str(video)), "camera test", backoff_s=(0.05, 0.1),
                             notify=messages.append)
    frames = iter(source)
    first = [next(frames) for _ in range(5)]
    assert [round(int(f[0, 0, 0]) / 40) for f in first] == [0, 1, 2, 3, 4]  # MJPG: within a few grey levels
    video.rename(away)
    threading.Timer(0.5, lambda: away.rename(video)).start()
    again = next(frames)  # blocks through failed reopen tries until the file is back
    assert int(again[0, 0, 0]) < 10 and source.reopened == 1, "from the file's first frame again"
    assert "no images (unplugged?)" in messages[0] and "reopened after" in messages[1]
    tries = int(messages[1].split("after ")[1].split()[0])
    assert tries >= 3, "several failed tries with backoff while it was away"
    source.close()
    assert next(frames, None) is None


def test_a_single_image_is_held_and_a_short_clip_held_or_looped(tmp_path):
    """run --video-end (hold by default): a still image stays in view, a clip keeps its last image or starts over."""
    import itertools

    from seagr.perception.sources import ReplayingSource
    frames = _frames(3)
    still = tmp_path / "still.png"
    cv2.imwrite(str(still), frames[0])
    with open_source(str(still)) as ends:
        assert len(list(ends)) == 1, "at_end end: one image and the source ends (as before)"
    for at_end in ("hold", "loop"):
        with open_source(str(still), at_end=at_end) as held:
            got = list(itertools.islice(held, 40))
        assert len(got) == 40 and all(np.array_equal(g, frames[0]) for g in got), at_end
    folder = tmp_path / "clip"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i}.png"), f)
    with open_source(str(folder), at_end="hold") as held:
        assert isinstance(held, ReplayingSource)
        got = list(itertools.islice(held, 8))
    assert [next(i for i, f in enumerate(frames) if np.array_equal(g, f)) for g in got] == [0, 1, 2, 2, 2, 2, 2, 2]
    with open_source(str(folder), at_end="loop") as looped:
        got = list(itertools.islice(looped, 8))
        assert looped.passes == 2
    assert [next(i for i, f in enumerate(frames) if np.array_equal(g, f)) for g in got] == [0, 1, 2, 0, 1, 2, 0, 1]
    with pytest.raises(SourceError, match="at_end must be one of hold, loop, end"):
        open_source(str(still), at_end="forever")


def test_a_held_image_keeps_the_session_camera_going(tmp_path):
    """What run --video still.png does: LatestImage keeps delivering new images at the pace, and never ends."""
    from seagr.session.camera import LatestImage
    still = tmp_path / "still.png"
    cv2.imwrite(str(still), _frames(1)[0])
    images = LatestImage(open_source(str(still), at_end="hold"), pace_fps=50.0)
    try:
        seen = 0
        for _ in range(20):
            seen, image = images.next(seen, 5.0)
            assert image is not None and not images.ended
        assert seen >= 20
    finally:
        images.stop()
    ended = LatestImage(open_source(str(still)), pace_fps=50.0)
    try:
        from polling import wait_until
        assert wait_until(lambda: ended.ended, 5.0), "at_end end: the source ends after its one image"
    finally:
        ended.stop()
