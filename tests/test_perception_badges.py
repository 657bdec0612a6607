"""Badges encoded by independent encoders (segno, libzint), degraded, read with zxing-cpp; ids and votes."""
import cv2
import numpy as np
import pytest

from perception_support import badge_frame, badge_text, code_modules, render_code
from seagr.perception import Badge, BadgeReader, BadgeVote, Box, badge_id_from

FORMATS = ("QRCode", "Aztec", "DataMatrix")
MILD = ("clean", "blur", "tilt", "noise", "jpeg", "mild-all")
SIZES_PX = (100, 120, 160, 220)


@pytest.fixture(scope="module")
def reader():
    return BadgeReader()


@pytest.mark.parametrize("fmt", FORMATS)
def test_at_least_99_percent_of_mildly_degraded_badges_100px_and_up(reader, fmt):
    """The acceptance figure: 300 badges per format, every size >= 100 px, every mild degradation."""
    rng = np.random.default_rng(FORMATS.index(fmt) + 100)
    failures = []
    n = 300
    for i in range(n):
        text = badge_text(fmt, i)
        size_px, degradation = SIZES_PX[i % len(SIZES_PX)], MILD[i % len(MILD)]
        frame = badge_frame(fmt, text, size_px, degradation, rng)
        badges = reader.read(frame)
        if not any(b.text == text and b.format == fmt for b in badges):
            failures.append((i, size_px, degradation))
    assert len(failures) <= n // 100, failures


def test_retries_read_small_tilted_codes_a_single_pass_misses(reader):
    single = BadgeReader(retries=False)
    rng = np.random.default_rng(7)
    frames = [(badge_text("QRCode", i), badge_frame("QRCode", badge_text("QRCode", i), 60, "tilt", rng))
              for i in range(24)]
    with_retries = sum(any(b.text == t for b in reader.read(f)) for t, f in frames)
    one_pass = sum(any(b.text == t for b in single.read(f)) for t, f in frames)
    assert with_retries >= 20 and with_retries >= one_pass + 6, (with_retries, one_pass)


def _place(frame, image, x, y):
    frame[y:y + image.shape[0], x:x + image.shape[1]] = image


def test_several_codes_in_one_frame_with_their_boxes(reader):
    frame = np.full((480, 640), 170, np.uint8)
    qr = render_code(code_modules("QRCode", "SEAGR-000001"), 120)
    dm = render_code(code_modules("DataMatrix", "https://conf.example.org/b/SEAGR-000002"), 140)
    _place(frame, qr, 30, 40)
    _place(frame, dm, 380, 260)
    badges = {b.format: b for b in reader.read(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))}
    assert set(badges) == {"QRCode", "DataMatrix"}
    assert badges["QRCode"].badge_id == "SEAGR-000001"
    assert badges["DataMatrix"].badge_id == "SEAGR-000002"
    q = badges["QRCode"].box
    quiet_px = (qr.shape[1] - 120) // 2
    assert abs(q.x - (30 + quiet_px)) <= 3 and abs(q.y - (40 + quiet_px)) <= 3 and abs(q.w - 120) <= 6
    d = badges["DataMatrix"].box
    assert 380 < d.x < 420 and 260 < d.y < 300 and abs(d.w - 140) <= 8


def test_no_codes_in_a_photo(reader):
    from skimage import data
    assert reader.read(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)) == []


def test_formats_can_be_restricted():
    frame = np.full((300, 300), 255, np.uint8)
    _place(frame, render_code(code_modules("Aztec", "SEAGR-42"), 120), 60, 60)
    assert [b.badge_id for b in BadgeReader().read(frame)] == ["SEAGR-42"]
    assert BadgeReader(formats=("QRCode",)).read(frame) == []
    with pytest.raises(ValueError, match="unknown badge formats"):
        BadgeReader(formats=("EAN13",))


def test_a_configured_pattern_picks_the_id(reader):
    frame = np.full((300, 300), 255, np.uint8)
    _place(frame, render_code(code_modules("QRCode", "EVT2026;att=00417;seat=B3"), 150), 40, 40)
    (badge,) = reader.read(frame)
    assert badge.badge_id is None  # not a plain id, URL or vCard
    (badge,) = BadgeReader(pattern=r"att=(?P<id>\d+)").read(frame)
    assert badge.badge_id == "00417" and badge.text == "EVT2026;att=00417;seat=B3"
    assert badge.as_dict()["box"].keys() == {"x", "y", "w", "h"}


@pytest.mark.parametrize("text, expected", [
    ("SEAGR-000123", "SEAGR-000123"),
    ("  A17  ", "A17"),
    ("hello world", None),
    ("", None),
    ("x" * 65, None),
    ("https://conf.example.org/attendee?badge=000417&ev=x", "000417"),
    ("https://conf.example.org/a?ID=B-9", "B-9"),
    ("https://conf.example.org/attendees/SEAGR-77/", "SEAGR-77"),
    ("https://conf.example.org/", None),
    ("BEGIN:VCARD\r\nVERSION:3.0\r\nFN:Ada\r\nUID:urn:uuid:A000123\r\nEND:VCARD", "A000123"),
    ("BEGIN:VCARD\nVERSION:4.0\nX-BADGE-ID;TYPE=x:B77\nUID:other\nEND:VCARD", "B77"),
    ("BEGIN:VCARD\nVERSION:3.0\nFN:Ada\nNOTE:Badge ID: C-5\nEND:VCARD", "C-5"),
    ("BEGIN:VCARD\nVERSION:3.0\nFN:Ada Lovelace\nEND:VCARD", None),
    ("BEGIN:VCARD\nVERSION:3.0\nUID:A0\n 00042\nEND:VCARD", "A000042"),  # a folded line
])
def test_badge_id_rules(text, expected):
    assert badge_id_from(text) == expected


def test_badge_id_patterns():
    assert badge_id_from("ticket 12345 row 2", r"ticket (\d+)") == "12345"
    assert badge_id_from("ticket 12345 row 2", r"\d{5}") == "12345"
    assert badge_id_from("ticket 12345", r"seat (\d+)") is None
    assert badge_id_from("id=7;name=x", r"name=(?P<n>\w+);?|id=(?P<id>\d+)") == "7"


def _badge(badge_id):
    return Badge(text=str(badge_id), format="QRCode", badge_id=badge_id, box=Box(0, 0, 1, 1))


def test_vote_over_frames():
    vote = BadgeVote(window=5)
    assert vote.winner() is None
    vote.add([_badge("A")])
    assert vote.winner() is None and vote.winner(min_votes=1) == "A"
    vote.add([_badge("A"), _badge("A")])  # the same id twice in one frame is one vote
    assert vote.votes["A"] == 2 and vote.winner() == "A"
    vote.add([_badge("B"), _badge(None)])
    vote.add([_badge("B")])
    assert vote.winner() is None  # a tie is no winner
    vote.add([_badge("B")])
    assert vote.winner() == "B"
    for _ in range(3):
        vote.add([])  # the oldest frames leave the window
    assert vote.votes == {"B": 2} and vote.winner() == "B" and vote.winner(min_votes=3) is None
    vote.reset()
    assert vote.winner(min_votes=1) is None
    with pytest.raises(ValueError):
        BadgeVote(window=0)


def test_read_refuses_bad_frames(reader):
    with pytest.raises(TypeError):
        reader.read(np.zeros((10, 10), np.float64))


@pytest.mark.parametrize("shape", [(1, 1), (2, 3), (5, 300), (300, 5)])
def test_frames_a_few_pixels_across_hold_no_code(reader, shape):
    assert reader.read(np.full(shape, 255, np.uint8)) == []


def test_a_retry_budget_bounds_the_work_on_frames_without_codes():
    from skimage import data

    class CountingReader(BadgeReader):
        def _decode(self, *args, **options):
            self.passes = getattr(self, "passes", 0) + 1
            return super()._decode(*args, **options)

    photo = cv2.resize(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY), (640, 480))
    zero, unbounded = CountingReader(retry_budget_ms=0), CountingReader()
    assert zero.read(photo) == [] and unbounded.read(photo) == []
    assert zero.passes == 1  # the whole-frame pass only
    assert unbounded.passes > 10  # regions at three sizes, sharpened, rescaled, tiles
    with pytest.raises(ValueError):
        BadgeReader(retry_budget_ms=-1)


def test_rectangular_datamatrix(reader):
    import zint
    symbol = zint.Symbol()
    symbol.symbology = zint.Symbology.DATAMATRIX
    symbol.option_3 = 101  # DM_DMRE: rectangular extensions allowed
    symbol.option_2 = 26   # 12x26, a rectangular size
    symbol.encode("SEAGR-000321")
    bits = np.unpackbits(np.array(symbol.encoded_data), axis=1, bitorder="little")
    modules = bits[:symbol.rows, :symbol.width].astype(bool)
    assert modules.shape[0] < modules.shape[1]
    frame = np.full((300, 400), 240, np.uint8)
    _place(frame, render_code(modules, 200), 60, 100)
    (badge,) = reader.read(frame)
    assert badge.format == "DataMatrix" and badge.badge_id == "SEAGR-000321"


# PDF417 badges the reader missed before it deconvolved wide codes' regions (checked against that
# code): (code px, seed of the frames' generator, index of the frame drawn from it).
_TILTED_BLURRED_MISSED_BEFORE = ((200, 1, 2), (200, 6, 1), (200, 6, 2), (200, 7, 2), (200, 8, 1), (200, 8, 2),
                                 (150, 3, 0), (150, 5, 0), (150, 7, 0))
_BLURRED_MISSED_BEFORE = ((150, 1, 0), (150, 2, 1), (150, 3, 2), (150, 4, 2), (150, 6, 1), (150, 9, 2))


def _pdf417_frame(size_px, seed, index, degradation):
    """The index-th PDF417 badge frame (payload badge_text(index)) drawn from a generator seeded with seed."""
    rng = np.random.default_rng(seed)
    for i in range(index + 1):
        text = badge_text("PDF417", i)
        frame = badge_frame("PDF417", text, size_px, degradation, rng)
    return text, frame


@pytest.mark.parametrize("degradation, cases", [("mild-all", _TILTED_BLURRED_MISSED_BEFORE),
                                                ("blur", _BLURRED_MISSED_BEFORE)])
def test_tilted_and_blurred_pdf417_badges_are_read_after_deconvolution(reader, degradation, cases):
    """Tilted 10-25 degrees in perspective, blurred 0.6-1.2 px, noisy and JPEG'd (mild-all), or blurred only."""
    missed = []
    for size_px, seed, index in cases:
        text, frame = _pdf417_frame(size_px, seed, index, degradation)
        if not any(b.text == text and b.format == "PDF417" for b in reader.read(frame)):
            missed.append((size_px, seed, index))
    assert len(missed) <= 1, missed


def test_deconvolution_retries_stop_at_the_retry_budget(monkeypatch):
    """No deconvolution without budget; a budget of N attempts' worth of a fake clock runs N retries."""
    from seagr.perception import badges

    text, frame = _pdf417_frame(*_BLURRED_MISSED_BEFORE[0], "blur")
    calls = []
    real = badges.wiener_deblurred
    monkeypatch.setattr(badges, "wiener_deblurred", lambda *args: calls.append(args) or real(*args))
    zero = BadgeReader(retry_budget_ms=0)
    assert zero.read(frame) == [] and zero.retries_tried == 0 and calls == []
    unbounded = BadgeReader()
    assert [b.text for b in unbounded.read(frame)] == [text] and calls
    ticks = iter(np.arange(0.0, 100.0, 0.002))  # a clock that advances 2 ms each time it is read
    # read at 0 ms; attempts start at 2, 4 and 6 ms; 8 ms stops (the tracker's clock is its thread's CPU time)
    bounded = BadgeReader(retry_budget_ms=7, clock=lambda: float(next(ticks)))
    assert bounded.read(frame) == [] and bounded.retries_tried == 3
    # A PDF417-like texture that is no code (random modules): the deconvolution attempts all run and fail.
    rng = np.random.default_rng(5)
    fake = np.full((480, 640), 140, np.uint8)
    bars = render_code(np.repeat(rng.random((24, 103)) < 0.5, 3, axis=0), 200)
    fake[150:150 + bars.shape[0], 200:200 + bars.shape[1]] = bars
    fake = cv2.GaussianBlur(fake, (0, 0), 1.0)
    first_deblur = min(len(badges.long_code_quads(fake)), badges._MAX_LONG_REGIONS) * len(badges._LONG_WIDTHS_PX)
    assert first_deblur > 0, "the texture is taken for a wide code"
    calls.clear()
    assert bounded.read(fake, first_retry=first_deblur) == [] and bounded.retries_tried == 3
    assert len(calls) == 2, "three deconvolution attempts within the budget: two deconvolutions, the third reuses one"
    bounded.retry_budget_ms = 1e4
    assert [b.text for b in bounded.read(frame)] == [text] and 3 < bounded.retries_tried


def test_wiener_deblurring_restores_the_contrast_of_thin_bars():
    """Bars 2 px wide (a PDF417 module at 200 px) blurred by 1 px lose most of their contrast; deconvolution restores it."""
    from seagr.perception.badges import wiener_deblurred

    bars = np.tile(np.where(np.arange(120) // 2 % 2 == 0, 30, 230).astype(np.uint8), (60, 1))
    blurred = cv2.GaussianBlur(bars, (0, 0), 1.0)
    restored = wiener_deblurred(blurred, 1.0)
    inner = (slice(10, -10), slice(10, -10))
    assert restored.shape == bars.shape and restored.dtype == np.uint8
    assert blurred[inner].std() < 0.4 * bars[inner].std()
    assert restored[inner].std() > 0.8 * bars[inner].std()
    assert np.abs(restored[inner].astype(int) - bars[inner]).mean() < 25


def test_a_pdf417_too_fine_to_read_is_measured_per_module():
    """A 137-module PDF417 at 100 px (0.73 px a module) cannot be read; too_fine_codes finds its region and measures
    its module from its start bar; a code fine enough is read and nothing is said; photos and other codes say nothing."""
    from perception_support import astronaut_bgr, camera_bgr, scene_640x480

    from seagr.perception.badges import MIN_PX_PER_MODULE, too_fine_codes
    reader = BadgeReader()
    rng = np.random.default_rng(11)
    url = badge_text("PDF417", 1)
    modules = code_modules("PDF417", url).shape[1]
    measured = []
    for degradation in ("clean", "noise", "jpeg"):
        for size_px, truth in ((100, 100 / modules), (123, 123 / modules)):
            frame = badge_frame("PDF417", url, size_px, degradation, rng)
            read = reader.read(frame)
            assert read == [], (size_px, degradation)
            (fine,) = too_fine_codes(frame, read)
            assert abs(fine.px_per_module - truth) <= 0.2 * truth, (size_px, degradation, fine)
            assert abs(fine.width_px - size_px) <= 0.15 * size_px, fine
            assert f"about {fine.px_per_module:.1f} px per module; needs >= 1.5" in fine.message()
            measured.append(fine.as_dict()["px_per_module"])
    assert max(measured) < MIN_PX_PER_MODULE
    for size_px in (250, 300):
        frame = badge_frame("PDF417", url, size_px, "clean", rng)
        read = reader.read(frame)
        assert [b.text for b in read] == [url] and too_fine_codes(frame, read) == []
    photos = [scene_640x480(astronaut_bgr(), 0.9, 60, 0), cv2.resize(camera_bgr(), (640, 480))]
    codes = [badge_frame(fmt, badge_text(fmt, 1), px, "mild-all", rng) for fmt in FORMATS for px in (60, 100)]
    for frame in photos + codes:
        assert too_fine_codes(frame, reader.read(frame)) == []
