//! Observation frames: JSON sequences and frames, PLY, raw little-endian f32.
//!
//! A *frame* is one unordered cloud of 3D points captured at one time, in seconds. Frames
//! are numbered from 0 in upload order; frame `i` without a time is at `i / 30` s
//! ([`DEFAULT_FPS`]). Every refusal of something inside a frame names the frame
//! (`frame 3: …`) and, where it is known, the point (`frame 3, point 17: …` or
//! `frame 3, points[17][2]: …`); JSON syntax errors also give the line and column.
//!
//! # JSON sequence
//!
//! One document holding every frame:
//!
//! ```json
//! {
//!   "name": "walk",
//!   "frames": [
//!     {"time": 0.0, "points": [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]},
//!     {"points": [[0.1, 0.2, 0.35], [0.4, 0.5, 0.65]]}
//!   ]
//! }
//! ```
//!
//! - `name` (optional string or `null`): a label for the sequence.
//! - `frames` (required array, at least one frame): the frames in capture order, each a
//!   *JSON frame* as below.
//!
//! # JSON frame
//!
//! `{"time"?: number, "points": [[x, y, z], ...]}`
//!
//! - `time` (optional number or `null`): capture time in seconds, finite and `≥ 0`.
//!   Omitted, frame `i` is at `i / 30` s.
//! - `points` (required, non-empty array): each point is an array of exactly 3 finite
//!   numbers `[x, y, z]` (integers are accepted as numbers).
//!
//! Fields other than these are refused, naming the field (a misspelt `"point"` would
//! otherwise silently drop a frame's data). Numbers too large for a 64-bit float (`1e999`)
//! are refused. The body is UTF-8 JSON (a leading byte order mark is skipped); syntax
//! errors give the line and column.
//!
//! # PLY frame
//!
//! One frame per file, `format ascii 1.0`, `format binary_little_endian 1.0` or
//! `format binary_big_endian 1.0`. The points are the `x`, `y` and `z` properties of the
//! `vertex` element; each must be declared once, as `float`/`float32` or
//! `double`/`float64`. Other vertex properties (normals, colours, lists) and other
//! elements (`face`, …, before or after `vertex`) are ignored, as are `comment` and
//! `obj_info` lines. In ASCII files values are separated by any whitespace. The header
//! carries no time: it is given beside the file (or defaults to `i / 30` s).
//!
//! ```text
//! ply
//! format binary_little_endian 1.0
//! element vertex 1314
//! property float x
//! property float y
//! property float z
//! end_header
//! <1314 × 12 bytes>
//! ```
//!
//! The vertex count of the header is checked against the per-frame point limit and
//! against the bytes that follow the header before anything is read.
//!
//! # Raw f32 frame
//!
//! The points as consecutive little-endian IEEE-754 `f32` triples `x y z x y z …`, no
//! header: the length is 12 bytes per point and must be a multiple of 12. The time is
//! given beside the body (or defaults to `i / 30` s).
//!
//! # Writers
//!
//! [`write_sequence_json`] writes the JSON sequence format with every frame's `time`
//! (and `name` when there is one), each number in the shortest form that reads back to
//! the same `f64`. [`write_ply`] writes one frame as a `vertex` element of `float` (f32)
//! `x`, `y`, `z` in the chosen [`PlyEncoding`]; the time is not stored.
//!
//! # What every format refuses
//!
//! A frame with no points; more points than [`Limits::max_points_per_frame`] (refused as
//! soon as the count passes the limit, before the points are stored); a coordinate that
//! is not finite (NaN, ±∞); a time that is not finite or is negative. A sequence further
//! refuses more frames than [`Limits::max_frames`] and times that do not strictly
//! increase from one frame to the next ([`check_times`]; the skinned glTF animation needs
//! strictly increasing key times).

use std::cell::{Cell, RefCell};
use std::fmt;
use std::io::{BufRead, Cursor, Read};

use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_ply::{ElementDef, PlyFormat, PlyHeader, PlyReader, PropertyType, ScalarType};

use crate::geometry::{Frame, Vec3};
use crate::io::{DEFAULT_FPS, InputError, Limits};

/// A sequence document: `{"name"?, "frames": [{"time"?, "points": [[x, y, z], ...]}, ...]}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// Optional name.
    pub name: Option<String>,
    /// The frames, in order.
    pub frames: Vec<Frame>,
}

/// The byte encoding [`write_ply`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// `format ascii 1.0`: one `x y z` line per point.
    Ascii,
    /// `format binary_little_endian 1.0`.
    BinaryLittleEndian,
    /// `format binary_big_endian 1.0`.
    BinaryBigEndian,
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// The time of frame `index`: `time` when given, else `index / DEFAULT_FPS`; refused
/// unless finite and non-negative.
fn frame_time(index: usize, time: Option<f64>) -> Result<f64, InputError> {
    let time = time.unwrap_or(index as f64 / DEFAULT_FPS);
    if time.is_finite() && time >= 0.0 {
        Ok(time)
    } else {
        Err(InputError::in_frame(
            index,
            "time",
            format!("time {time} is not a finite, non-negative number of seconds"),
        ))
    }
}

/// Checks that every frame's time is finite, non-negative and later than the previous
/// frame's: the order a sequence of frames read one by one must have.
pub fn check_times(frames: &[Frame]) -> Result<(), InputError> {
    for (index, frame) in frames.iter().enumerate() {
        frame_time(index, Some(frame.time))?;
    }
    for (index, pair) in frames.windows(2).enumerate() {
        let (before, after) = (pair[0].time, pair[1].time);
        if !(after > before) {
            return Err(InputError::in_frame(
                index + 1,
                "time",
                format!(
                    "time {after} s is not after frame {index}'s time {before} s; frame times \
                     must strictly increase"
                ),
            ));
        }
    }
    Ok(())
}

/// The first coordinate of `xyz` that is not finite, with its axis index.
fn non_finite(xyz: [f64; 3]) -> Option<(usize, f64)> {
    xyz.iter()
        .copied()
        .enumerate()
        .find(|(_, value)| !value.is_finite())
}

/// The refusal of a non-finite coordinate.
fn non_finite_message(axis: usize, value: f64) -> String {
    format!(
        "coordinate {} is {value}; coordinates must be finite numbers",
        AXES[axis]
    )
}

/// The refusal of a frame without points.
fn empty_frame(index: usize) -> InputError {
    InputError::in_frame(
        index,
        "",
        "the frame has no points; a frame needs at least one",
    )
}

/// The refusal of a frame with more points than the limit.
fn too_many_points(
    index: usize,
    detail: &str,
    announced: Option<usize>,
    limit: usize,
) -> InputError {
    let count = match announced {
        Some(count) => format!("{count} points"),
        None => format!("more than {limit} points"),
    };
    InputError::in_frame(
        index,
        detail,
        format!("the frame has {count}; the limit is {limit} points per frame"),
    )
}

/// Checks a frame's point count against the limit and emptiness.
fn check_count(index: usize, count: usize, limits: &Limits) -> Result<(), InputError> {
    if count == 0 {
        return Err(empty_frame(index));
    }
    if count > limits.max_points_per_frame {
        return Err(too_many_points(
            index,
            "",
            Some(count),
            limits.max_points_per_frame,
        ));
    }
    Ok(())
}

/// A name from the input, shortened for a message.
fn shown(name: &str) -> String {
    const MAX: usize = 64;
    match name.char_indices().nth(MAX) {
        Some((cut, _)) => format!("{}…", &name[..cut]),
        None => name.to_string(),
    }
}

// ---------------------------------------------------------------------------------------
// JSON
// ---------------------------------------------------------------------------------------

/// Where inside a JSON document the reader is, for errors raised by `serde_json` itself
/// (syntax, wrong type).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Place {
    /// The document, or a frame object outside its fields.
    Top,
    /// The value of a named field.
    Field(&'static str),
    /// `points[i]`.
    Point(usize),
    /// `points[i][j]`.
    Coordinate(usize, usize),
}

impl Place {
    fn detail(self) -> String {
        match self {
            Place::Top => String::new(),
            Place::Field(name) => name.to_string(),
            Place::Point(i) => format!("points[{i}]"),
            Place::Coordinate(i, j) => format!("points[{i}][{j}]"),
        }
    }
}

/// What the JSON visitors share: the limits, where they are, and the first refusal they
/// raised (a serde error only stops the parser; the refusal is the report).
struct JsonState<'l> {
    limits: &'l Limits,
    frame: Cell<Option<usize>>,
    place: Cell<Place>,
    refusal: RefCell<Option<InputError>>,
}

impl<'l> JsonState<'l> {
    fn new(limits: &'l Limits, frame: Option<usize>) -> Self {
        Self {
            limits,
            frame: Cell::new(frame),
            place: Cell::new(Place::Top),
            refusal: RefCell::new(None),
        }
    }

    /// Records `refusal` (unless one is already recorded) and returns the error that stops
    /// the parser.
    fn refuse<E: de::Error>(&self, refusal: InputError) -> E {
        let error = E::custom(&refusal);
        let mut slot = self.refusal.borrow_mut();
        if slot.is_none() {
            *slot = Some(refusal);
        }
        error
    }

    /// The report of a failed parse: the recorded refusal, or `serde_json`'s error at the
    /// place the reader was.
    fn report(&self, error: serde_json::Error) -> InputError {
        if let Some(refusal) = self.refusal.borrow_mut().take() {
            return refusal;
        }
        let message = match error.classify() {
            serde_json::error::Category::Syntax => format!("malformed JSON: {error}"),
            serde_json::error::Category::Eof => format!("the JSON ends early: {error}"),
            serde_json::error::Category::Data | serde_json::error::Category::Io => {
                format!("invalid value: {error}")
            }
        };
        let place = self.place.get();
        match (self.frame.get(), place) {
            (Some(frame), _) => InputError::in_frame(frame, &place.detail(), message),
            (None, Place::Top) => InputError::whole(message),
            (None, _) => InputError::at(place.detail(), message),
        }
    }
}

/// The JSON text of a body: refuses empty and non-UTF-8 bodies, skips a byte order mark.
fn json_text(bytes: &[u8], frame: Option<usize>) -> Result<&[u8], InputError> {
    let refuse = |message: String| match frame {
        Some(frame) => InputError::in_frame(frame, "", message),
        None => InputError::whole(message),
    };
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if let Err(error) = std::str::from_utf8(bytes) {
        return Err(refuse(format!(
            "the body is not UTF-8 text (invalid byte at offset {}); expected JSON",
            error.valid_up_to()
        )));
    }
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err(refuse(
            "the body is empty; expected a JSON object".to_string(),
        ));
    }
    Ok(bytes)
}

/// Runs `seed` over the whole of `text` (trailing characters refused).
fn parse_json<'a, S: DeserializeSeed<'a>>(
    text: &'a [u8],
    state: &JsonState<'_>,
    seed: S,
) -> Result<S::Value, InputError> {
    let mut deserializer = serde_json::Deserializer::from_slice(text);
    seed.deserialize(&mut deserializer)
        .and_then(|value| deserializer.end().map(|()| value))
        .map_err(|error| state.report(error))
}

/// Reads a JSON sequence document `{"name"?, "frames": [...]}` (see the module docs).
pub fn read_sequence_json(bytes: &[u8], limits: &Limits) -> Result<Sequence, InputError> {
    let text = json_text(bytes, None)?;
    let state = JsonState::new(limits, None);
    let sequence = parse_json(text, &state, SequenceSeed { state: &state })?;
    check_times(&sequence.frames)?;
    Ok(sequence)
}

/// Reads one JSON frame `{"time"?, "points"}` that will be frame `index` of a sequence:
/// errors name that index and the time defaults to `index / 30` s.
pub fn read_frame_json(bytes: &[u8], index: usize, limits: &Limits) -> Result<Frame, InputError> {
    let text = json_text(bytes, Some(index))?;
    let state = JsonState::new(limits, Some(index));
    parse_json(
        text,
        &state,
        FrameSeed {
            state: &state,
            index,
        },
    )
}

/// The sequence object.
struct SequenceSeed<'s, 'l> {
    state: &'s JsonState<'l>,
}

impl<'de> DeserializeSeed<'de> for SequenceSeed<'_, '_> {
    type Value = Sequence;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Sequence, D::Error> {
        deserializer.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for SequenceSeed<'_, '_> {
    type Value = Sequence;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(r#"a sequence object {"name"?, "frames": [...]}"#)
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Sequence, A::Error> {
        let state = self.state;
        let mut name: Option<Option<String>> = None;
        let mut frames: Option<Vec<Frame>> = None;
        loop {
            state.place.set(Place::Top);
            let Some(key) = map.next_key::<String>()? else {
                break;
            };
            let duplicate = match key.as_str() {
                "name" => name.is_some(),
                "frames" => frames.is_some(),
                other => {
                    return Err(state.refuse(InputError::whole(format!(
                        "unknown top-level field `{}`; a sequence has only `name` and `frames`",
                        shown(other)
                    ))));
                }
            };
            if duplicate {
                return Err(state.refuse(InputError::whole(format!("duplicate field `{key}`"))));
            }
            if key == "name" {
                state.place.set(Place::Field("name"));
                name = Some(map.next_value()?);
            } else {
                state.place.set(Place::Field("frames"));
                frames = Some(map.next_value_seed(FramesSeed { state })?);
            }
        }
        state.place.set(Place::Top);
        let frames = frames.ok_or_else(|| {
            state.refuse(InputError::whole(
                "missing field `frames`: a sequence is {\"name\"?, \"frames\": [...]}",
            ))
        })?;
        if frames.is_empty() {
            return Err(state.refuse(InputError::at(
                "frames",
                "the sequence has no frames; it needs at least one",
            )));
        }
        Ok(Sequence {
            name: name.flatten(),
            frames,
        })
    }
}

/// The `frames` array: counts frames against the limit and tells the state which frame
/// it is in.
struct FramesSeed<'s, 'l> {
    state: &'s JsonState<'l>,
}

impl<'de> DeserializeSeed<'de> for FramesSeed<'_, '_> {
    type Value = Vec<Frame>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Vec<Frame>, D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for FramesSeed<'_, '_> {
    type Value = Vec<Frame>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of frames")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<Frame>, A::Error> {
        let state = self.state;
        let limit = state.limits.max_frames;
        let mut frames = Vec::new();
        loop {
            let index = frames.len();
            state.frame.set(Some(index));
            state.place.set(Place::Top);
            if index == limit {
                if seq.next_element::<IgnoredAny>()?.is_some() {
                    return Err(state.refuse(InputError::in_frame(
                        index,
                        "",
                        format!("the sequence has more than {limit} frames, the limit"),
                    )));
                }
                break;
            }
            match seq.next_element_seed(FrameSeed { state, index })? {
                Some(frame) => frames.push(frame),
                None => break,
            }
        }
        state.frame.set(None);
        state.place.set(Place::Field("frames"));
        Ok(frames)
    }
}

/// One frame object, frame number `index`.
struct FrameSeed<'s, 'l> {
    state: &'s JsonState<'l>,
    index: usize,
}

impl<'de> DeserializeSeed<'de> for FrameSeed<'_, '_> {
    type Value = Frame;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Frame, D::Error> {
        deserializer.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for FrameSeed<'_, '_> {
    type Value = Frame;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(r#"a frame object {"time"?, "points": [[x, y, z], ...]}"#)
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Frame, A::Error> {
        let (state, index) = (self.state, self.index);
        let mut time: Option<Option<f64>> = None;
        let mut points: Option<Vec<Vec3>> = None;
        loop {
            state.place.set(Place::Top);
            let Some(key) = map.next_key::<String>()? else {
                break;
            };
            let duplicate = match key.as_str() {
                "time" => time.is_some(),
                "points" => points.is_some(),
                other => {
                    return Err(state.refuse(InputError::in_frame(
                        index,
                        &format!("field `{}`", shown(other)),
                        "unknown field; a frame has only `time` and `points`",
                    )));
                }
            };
            if duplicate {
                return Err(state.refuse(InputError::in_frame(
                    index,
                    &format!("field `{key}`"),
                    "duplicate field",
                )));
            }
            if key == "time" {
                state.place.set(Place::Field("time"));
                time = Some(map.next_value()?);
            } else {
                state.place.set(Place::Field("points"));
                points = Some(map.next_value_seed(PointsSeed { state, index })?);
            }
        }
        state.place.set(Place::Top);
        let points = points.ok_or_else(|| {
            state.refuse(InputError::in_frame(
                index,
                "",
                "missing field `points`: a frame is {\"time\"?, \"points\": [[x, y, z], ...]}",
            ))
        })?;
        if points.is_empty() {
            return Err(state.refuse(empty_frame(index)));
        }
        let time = frame_time(index, time.flatten()).map_err(|refusal| state.refuse(refusal))?;
        Ok(Frame { time, points })
    }
}

/// A frame's `points` array: counts against the per-frame limit as it goes.
struct PointsSeed<'s, 'l> {
    state: &'s JsonState<'l>,
    index: usize,
}

impl<'de> DeserializeSeed<'de> for PointsSeed<'_, '_> {
    type Value = Vec<Vec3>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Vec<Vec3>, D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for PointsSeed<'_, '_> {
    type Value = Vec<Vec3>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of points [[x, y, z], ...]")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<Vec3>, A::Error> {
        let (state, index) = (self.state, self.index);
        let limit = state.limits.max_points_per_frame;
        let mut points = Vec::new();
        loop {
            let point = points.len();
            state.place.set(Place::Point(point));
            if point == limit {
                if seq.next_element::<IgnoredAny>()?.is_some() {
                    return Err(state.refuse(too_many_points(
                        index,
                        &format!("points[{point}]"),
                        None,
                        limit,
                    )));
                }
                break;
            }
            match seq.next_element_seed(PointSeed {
                state,
                index,
                point,
            })? {
                Some(xyz) => points.push(xyz),
                None => break,
            }
        }
        state.place.set(Place::Field("points"));
        Ok(points)
    }
}

/// One point `[x, y, z]`: exactly three finite numbers.
struct PointSeed<'s, 'l> {
    state: &'s JsonState<'l>,
    index: usize,
    point: usize,
}

impl<'de> DeserializeSeed<'de> for PointSeed<'_, '_> {
    type Value = Vec3;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Vec3, D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for PointSeed<'_, '_> {
    type Value = Vec3;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a point [x, y, z] of 3 numbers")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec3, A::Error> {
        let (state, index, point) = (self.state, self.index, self.point);
        let wrong_length = |what: String| {
            state.refuse(InputError::in_frame(
                index,
                &format!("points[{point}]"),
                format!("the point has {what}; a point is exactly 3 numbers [x, y, z]"),
            ))
        };
        let mut xyz = [0.0; 3];
        for (axis, value) in xyz.iter_mut().enumerate() {
            state.place.set(Place::Coordinate(point, axis));
            match seq.next_element::<f64>()? {
                Some(v) => *value = v,
                None => {
                    let what = match axis {
                        1 => "1 number".to_string(),
                        n => format!("{n} numbers"),
                    };
                    return Err(wrong_length(what));
                }
            }
        }
        state.place.set(Place::Point(point));
        if seq.next_element::<IgnoredAny>()?.is_some() {
            return Err(wrong_length("more than 3 numbers".to_string()));
        }
        if let Some((axis, value)) = non_finite(xyz) {
            return Err(state.refuse(InputError::in_frame(
                index,
                &format!("points[{point}][{axis}]"),
                non_finite_message(axis, value),
            )));
        }
        Ok(Vec3::new(xyz[0], xyz[1], xyz[2]))
    }
}

/// The JSON shape [`write_sequence_json`] writes.
#[derive(Serialize)]
struct SequenceOut<'a> {
    #[serde(skip_serializing_if = "Option::is_none")]
    name: Option<&'a str>,
    frames: Vec<FrameOut>,
}

#[derive(Serialize)]
struct FrameOut {
    time: f64,
    points: Vec<[f64; 3]>,
}

/// Writes a JSON sequence document (see the module docs), every frame's time included.
/// Reading it back with [`read_sequence_json`] gives the same sequence, bit for bit.
pub fn write_sequence_json(sequence: &Sequence) -> Vec<u8> {
    let document = SequenceOut {
        name: sequence.name.as_deref(),
        frames: sequence
            .frames
            .iter()
            .map(|frame| FrameOut {
                time: frame.time,
                points: frame.points.iter().map(|p| [p.x, p.y, p.z]).collect(),
            })
            .collect(),
    };
    serde_json::to_vec(&document).expect("strings, numbers and arrays always serialize")
}

// ---------------------------------------------------------------------------------------
// PLY
// ---------------------------------------------------------------------------------------

/// Reads one PLY frame that will be frame `index`: the `x`, `y`, `z` of its `vertex`
/// element (see the module docs). `time` defaults to `index / 30` s.
pub fn read_ply(
    bytes: &[u8],
    index: usize,
    time: Option<f64>,
    limits: &Limits,
) -> Result<Frame, InputError> {
    let time = frame_time(index, time)?;
    let (header, body_len) = read_ply_header(bytes, index)?;
    let vertex = find_vertex_element(&header, index)?;
    check_ply_size(&header, vertex, body_len, index, limits)?;
    let raw = read_ply_vertices(bytes, &header, vertex, index)?;
    let mut points = Vec::with_capacity(raw.len());
    for (point, xyz) in raw.into_iter().enumerate() {
        if let Some((axis, value)) = non_finite(xyz) {
            return Err(InputError::in_frame(
                index,
                &format!("point {point}"),
                non_finite_message(axis, value),
            ));
        }
        points.push(Vec3::new(xyz[0], xyz[1], xyz[2]));
    }
    Ok(Frame { time, points })
}

/// Parses the header; returns it with the number of bytes after it.
fn read_ply_header(bytes: &[u8], index: usize) -> Result<(PlyHeader, usize), InputError> {
    if bytes.is_empty() {
        return Err(InputError::in_frame(
            index,
            "",
            "the body is empty; expected a PLY file",
        ));
    }
    let mut cursor = Cursor::new(bytes);
    let header = PlyReader::from_reader(&mut cursor)
        .map(|reader| reader.header().clone())
        .map_err(|error| {
            InputError::in_frame(
                index,
                "header",
                format!("malformed PLY header: {}", error.0),
            )
        })?;
    let start = usize::try_from(cursor.position()).unwrap_or(bytes.len());
    Ok((header, bytes.len().saturating_sub(start)))
}

/// The position of the `vertex` element, after checking its `x`, `y`, `z` properties.
fn find_vertex_element(header: &PlyHeader, index: usize) -> Result<usize, InputError> {
    let position = header
        .elem_defs
        .iter()
        .position(|element| element.name == "vertex")
        .ok_or_else(|| {
            InputError::in_frame(
                index,
                "header",
                "the PLY file has no `vertex` element; the points are its x, y and z",
            )
        })?;
    let vertex = &header.elem_defs[position];
    for axis in AXES {
        let mut declared = vertex.properties.iter().filter(|p| p.name == axis);
        let refusal = match (declared.next(), declared.next()) {
            (None, _) => format!("the `vertex` element has no `{axis}` property"),
            (Some(_), Some(_)) => format!("the `vertex` element declares `{axis}` twice"),
            (Some(property), None) => match property.property_type {
                PropertyType::Scalar(ScalarType::F32 | ScalarType::F64) => continue,
                PropertyType::Scalar(other) => format!(
                    "property `{axis}` of the `vertex` element is {other}; x, y and z must be \
                     float (float32) or double (float64)"
                ),
                PropertyType::List { .. } => format!(
                    "property `{axis}` of the `vertex` element is a list; x, y and z must be \
                     float (float32) or double (float64)"
                ),
            },
        };
        return Err(InputError::in_frame(index, "header", refusal));
    }
    Ok(position)
}

/// The fewest bytes one row of `element` takes in `format`.
fn min_row_bytes(element: &ElementDef, format: PlyFormat) -> usize {
    element
        .properties
        .iter()
        .map(|property| match (format, &property.property_type) {
            // One character and one separator per value (a list: at least its count).
            (PlyFormat::Ascii, _) => 2,
            (_, PropertyType::Scalar(t)) => scalar_bytes(*t),
            (_, PropertyType::List { count_type, .. }) => scalar_bytes(*count_type),
        })
        .sum()
}

fn scalar_bytes(t: ScalarType) -> usize {
    match t {
        ScalarType::I8 | ScalarType::U8 => 1,
        ScalarType::I16 | ScalarType::U16 => 2,
        ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
        ScalarType::F64 => 8,
    }
}

/// Refuses a vertex count over the limit, or element counts (up to and including
/// `vertex`) that the body after the header cannot hold — before anything is allocated.
fn check_ply_size(
    header: &PlyHeader,
    vertex: usize,
    body_len: usize,
    index: usize,
    limits: &Limits,
) -> Result<(), InputError> {
    let count = header.elem_defs[vertex].count;
    check_count(index, count, limits).map_err(|refusal| InputError {
        location: format!("frame {index}, header"),
        ..refusal
    })?;
    let needed = header.elem_defs[..=vertex]
        .iter()
        .try_fold(0usize, |sum, element| {
            element
                .count
                .checked_mul(min_row_bytes(element, header.format))?
                .checked_add(sum)
        });
    // ASCII: the last value may end the file without a separator.
    let available = match header.format {
        PlyFormat::Ascii => body_len.saturating_add(1),
        _ => body_len,
    };
    match needed {
        Some(needed) if needed <= available => Ok(()),
        needed => Err(InputError::in_frame(
            index,
            "header",
            format!(
                "the header announces {count} vertices{}, at least {} bytes of {} data, but \
                 only {body_len} bytes follow the header",
                if vertex > 0 {
                    " after other elements"
                } else {
                    ""
                },
                needed.map_or_else(|| "more than 2^64".to_string(), |n| n.to_string()),
                header.format,
            ),
        )),
    }
}

/// Which element and row the PLY reader is in, for errors.
#[derive(Debug, Clone, Copy, Default)]
struct PlyProgress {
    element: usize,
    row: usize,
}

/// Reads the rows of the elements up to `vertex`, keeping the x, y, z of the vertices.
fn read_ply_vertices(
    bytes: &[u8],
    header: &PlyHeader,
    vertex: usize,
    index: usize,
) -> Result<Vec<[f64; 3]>, InputError> {
    let progress = Cell::new(PlyProgress::default());
    let skipped: Vec<bool> = header.elem_defs[..vertex]
        .iter()
        .map(|element| !element.properties.is_empty())
        .collect();
    let visitor = ElementsVisitor {
        skipped: &skipped,
        progress: &progress,
    };
    let result = match header.format {
        // serde-ply needs whitespace after the last ASCII value; a file may end without.
        PlyFormat::Ascii => decode_ply(Cursor::new(bytes).chain(&b"\n"[..]), visitor),
        _ => decode_ply(Cursor::new(bytes), visitor),
    };
    result.map_err(|error| {
        let at = progress.get();
        let detail = if at.element == vertex {
            format!("point {}", at.row)
        } else {
            let name = header
                .elem_defs
                .get(at.element)
                .map_or("?", |element| element.name.as_str());
            format!("element `{}` row {}", shown(name), at.row)
        };
        let message = if error.0.kind() == std::io::ErrorKind::UnexpectedEof {
            "the PLY body ends early (truncated file?)".to_string()
        } else {
            format!("malformed PLY body: {}", error.0)
        };
        InputError::in_frame(index, &detail, message)
    })
}

fn decode_ply<R: BufRead>(
    reader: R,
    visitor: ElementsVisitor<'_>,
) -> Result<Vec<[f64; 3]>, serde_ply::DeserializeError> {
    let mut ply = PlyReader::from_reader(reader)?;
    (&mut ply).deserialize_map(visitor)
}

/// Walks the elements: skips those before `vertex` (`skipped[i]`: whether element `i` has
/// properties to read past), then reads the vertex rows.
struct ElementsVisitor<'a> {
    skipped: &'a [bool],
    progress: &'a Cell<PlyProgress>,
}

impl<'de> Visitor<'de> for ElementsVisitor<'_> {
    type Value = Vec<[f64; 3]>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("PLY elements")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        for (element, &has_properties) in self.skipped.iter().enumerate() {
            self.progress.set(PlyProgress { element, row: 0 });
            if map.next_key::<IgnoredAny>()?.is_none() {
                return Err(de::Error::custom("an element of the header is missing"));
            }
            map.next_value_seed(SkipRows {
                has_properties,
                progress: self.progress,
            })?;
        }
        self.progress.set(PlyProgress {
            element: self.skipped.len(),
            row: 0,
        });
        if map.next_key::<IgnoredAny>()?.is_none() {
            return Err(de::Error::custom("the `vertex` element is missing"));
        }
        map.next_value_seed(VertexRows {
            progress: self.progress,
        })
    }
}

/// Reads past the rows of an element (none to read when it has no properties).
struct SkipRows<'a> {
    has_properties: bool,
    progress: &'a Cell<PlyProgress>,
}

impl<'de> DeserializeSeed<'de> for SkipRows<'_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for SkipRows<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("the rows of a PLY element")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        if !self.has_properties {
            return Ok(());
        }
        let mut at = self.progress.get();
        while seq.next_element::<SkipRow>()?.is_some() {
            at.row += 1;
            self.progress.set(at);
        }
        Ok(())
    }
}

/// One row read and dropped.
struct SkipRow;

impl<'de> Deserialize<'de> for SkipRow {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_map(SkipRowVisitor)
    }
}

struct SkipRowVisitor;

impl<'de> Visitor<'de> for SkipRowVisitor {
    type Value = SkipRow;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a PLY row")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<SkipRow, A::Error> {
        while map.next_entry::<IgnoredAny, IgnoredAny>()?.is_some() {}
        Ok(SkipRow)
    }
}

/// The vertex rows, as `[x, y, z]`.
struct VertexRows<'a> {
    progress: &'a Cell<PlyProgress>,
}

impl<'de> DeserializeSeed<'de> for VertexRows<'_> {
    type Value = Vec<[f64; 3]>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for VertexRows<'_> {
    type Value = Vec<[f64; 3]>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("the rows of the PLY vertex element")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        // The count was checked against the limit and the body length.
        let mut rows = Vec::with_capacity(seq.size_hint().unwrap_or(0));
        let mut at = self.progress.get();
        while let Some(xyz) = seq.next_element_seed(XyzRow)? {
            rows.push(xyz);
            at.row += 1;
            self.progress.set(at);
        }
        Ok(rows)
    }
}

/// The `x`, `y`, `z` of one vertex row; other properties are read past.
struct XyzRow;

impl<'de> DeserializeSeed<'de> for XyzRow {
    type Value = [f64; 3];

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<[f64; 3], D::Error> {
        deserializer.deserialize_struct("vertex", &AXES, self)
    }
}

impl<'de> Visitor<'de> for XyzRow {
    type Value = [f64; 3];

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a vertex row with x, y and z")
    }

    /// serde-ply's fast path for binary rows: the fields in the order asked for.
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 3], A::Error> {
        let mut xyz = [0.0; 3];
        for (axis, value) in xyz.iter_mut().enumerate() {
            *value = seq.next_element::<f64>()?.ok_or_else(|| {
                de::Error::custom(format!("the row has no `{}` value", AXES[axis]))
            })?;
        }
        Ok(xyz)
    }

    /// The general path: every property by name.
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<[f64; 3], A::Error> {
        let mut xyz = [None; 3];
        while let Some(key) = map.next_key::<PropertyName>()? {
            match key.axis {
                Some(axis) => xyz[axis] = Some(map.next_value::<f64>()?),
                None => {
                    map.next_value::<IgnoredAny>()?;
                }
            }
        }
        match xyz {
            [Some(x), Some(y), Some(z)] => Ok([x, y, z]),
            _ => Err(de::Error::custom("the row lacks x, y or z")),
        }
    }
}

/// A vertex property name: which axis it is, if any.
struct PropertyName {
    axis: Option<usize>,
}

impl<'de> Deserialize<'de> for PropertyName {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_identifier(PropertyNameVisitor)
    }
}

struct PropertyNameVisitor;

impl<'de> Visitor<'de> for PropertyNameVisitor {
    type Value = PropertyName;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a property name")
    }

    fn visit_bytes<E: de::Error>(self, name: &[u8]) -> Result<PropertyName, E> {
        Ok(PropertyName {
            axis: AXES.iter().position(|axis| axis.as_bytes() == name),
        })
    }

    fn visit_str<E: de::Error>(self, name: &str) -> Result<PropertyName, E> {
        self.visit_bytes(name.as_bytes())
    }
}

/// Writes a frame as PLY: a `vertex` element with `float` (f32) `x`, `y`, `z`, in the
/// given encoding. Coordinates are rounded to f32; the time is not stored.
pub fn write_ply(frame: &Frame, encoding: PlyEncoding) -> Vec<u8> {
    let format = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
        PlyEncoding::BinaryBigEndian => "binary_big_endian",
    };
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment written by rigidity\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nend_header\n",
        frame.points.len()
    )
    .into_bytes();
    for point in &frame.points {
        let xyz = [point.x as f32, point.y as f32, point.z as f32];
        match encoding {
            // `{}` of an f32 is the shortest text that reads back to the same f32.
            PlyEncoding::Ascii => {
                out.extend_from_slice(format!("{} {} {}\n", xyz[0], xyz[1], xyz[2]).as_bytes());
            }
            PlyEncoding::BinaryLittleEndian => {
                xyz.iter()
                    .for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
            }
            PlyEncoding::BinaryBigEndian => {
                xyz.iter()
                    .for_each(|v| out.extend_from_slice(&v.to_be_bytes()));
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------
// Raw f32
// ---------------------------------------------------------------------------------------

/// Reads one raw little-endian f32 `xyzxyz…` frame that will be frame `index`; the length
/// must be a multiple of 12. `time` defaults to `index / 30` s.
pub fn read_raw_f32(
    bytes: &[u8],
    index: usize,
    time: Option<f64>,
    limits: &Limits,
) -> Result<Frame, InputError> {
    let time = frame_time(index, time)?;
    if bytes.len() % 12 != 0 {
        return Err(InputError::in_frame(
            index,
            "",
            format!(
                "the body is {} bytes, not a multiple of 12 (3 little-endian f32 per point)",
                bytes.len()
            ),
        ));
    }
    check_count(index, bytes.len() / 12, limits)?;
    let mut points = Vec::with_capacity(bytes.len() / 12);
    for (point, chunk) in bytes.chunks_exact(12).enumerate() {
        let mut xyz = [0.0; 3];
        for (value, b) in xyz.iter_mut().zip(chunk.chunks_exact(4)) {
            *value = f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
        }
        if let Some((axis, value)) = non_finite(xyz) {
            return Err(InputError::in_frame(
                index,
                &format!("point {point}"),
                non_finite_message(axis, value),
            ));
        }
        points.push(Vec3::new(xyz[0], xyz[1], xyz[2]));
    }
    Ok(Frame { time, points })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits::default()
    }

    fn frame(time: f64, points: &[[f64; 3]]) -> Frame {
        Frame {
            time,
            points: points.iter().map(|p| Vec3::new(p[0], p[1], p[2])).collect(),
        }
    }

    /// The points rounded to f32, as PLY stores them.
    fn rounded(frame: &Frame) -> Vec<Vec3> {
        frame
            .points
            .iter()
            .map(|p| p.map(|v| f64::from(v as f32)))
            .collect()
    }

    fn sample() -> Frame {
        frame(
            0.25,
            &[[0.1, -2.5e-3, 3.0], [1e6, -0.0, 7.125], [-4.2, 5.5, 1e-7]],
        )
    }

    /// Asserts `error` is in frame `index` and its text contains every one of `parts`.
    #[track_caller]
    fn assert_refusal(error: &InputError, index: usize, parts: &[&str]) {
        let text = error.to_string();
        assert_eq!(error.frame, Some(index), "{text}");
        assert!(text.starts_with(&format!("frame {index}")), "{text}");
        for part in parts {
            assert!(text.contains(part), "{text:?} lacks {part:?}");
        }
    }

    fn ply(header_lines: &[&str], body: &[u8]) -> Vec<u8> {
        let mut out = format!("ply\n{}\nend_header\n", header_lines.join("\n")).into_bytes();
        out.extend_from_slice(body);
        out
    }

    // ---- round trips ----------------------------------------------------------------

    #[test]
    fn json_sequence_round_trips_bit_for_bit() {
        let sequence = Sequence {
            name: Some("walk \"fast\"".to_string()),
            frames: vec![
                sample(),
                frame(0.5, &[[0.3, 0.2, 0.1]]),
                frame(1.0 / 3.0, &[[f64::MAX, f64::MIN_POSITIVE, -1.0]]),
            ],
        };
        // Times must increase: reorder the last frame's time after the second.
        let mut sequence = sequence;
        sequence.frames[2].time = 0.5 + 1.0 / 3.0;
        let bytes = write_sequence_json(&sequence);
        assert_eq!(read_sequence_json(&bytes, &limits()).unwrap(), sequence);
    }

    #[test]
    fn json_sequence_defaults_name_and_times() {
        let text =
            br#"{"frames": [{"points": [[1, 2, 3]]}, {"points": [[4, 5, 6]], "time": null}]}"#;
        let sequence = read_sequence_json(text, &limits()).unwrap();
        assert_eq!(sequence.name, None);
        assert_eq!(sequence.frames[0], frame(0.0, &[[1.0, 2.0, 3.0]]));
        assert_eq!(sequence.frames[1], frame(1.0 / 30.0, &[[4.0, 5.0, 6.0]]));
        let unnamed = Sequence {
            name: None,
            frames: sequence.frames.clone(),
        };
        let written = write_sequence_json(&unnamed);
        assert!(!String::from_utf8_lossy(&written).contains("name"));
        assert_eq!(read_sequence_json(&written, &limits()).unwrap(), unnamed);
    }

    #[test]
    fn json_frame_round_trips_and_defaults_time() {
        let text = br#"{"time": 0.25, "points": [[0.1, -0.0025, 3], [1e6, -0.0, 7.125], [-4.2, 5.5, 1e-7]]}"#;
        let mut expected = sample();
        expected.points[1].y = -0.0;
        assert_eq!(read_frame_json(text, 4, &limits()).unwrap(), expected);
        let untimed = read_frame_json(b"\xEF\xBB\xBF {\"points\": [[1, 2, 3]]} ", 6, &limits());
        assert_eq!(untimed.unwrap(), frame(0.2, &[[1.0, 2.0, 3.0]]));
    }

    #[test]
    fn ply_round_trips_in_every_encoding() {
        let original = sample();
        for encoding in [
            PlyEncoding::Ascii,
            PlyEncoding::BinaryLittleEndian,
            PlyEncoding::BinaryBigEndian,
        ] {
            let bytes = write_ply(&original, encoding);
            let read = read_ply(&bytes, 3, Some(0.75), &limits()).unwrap();
            assert_eq!(read.points, rounded(&original), "{encoding:?}");
            assert_eq!(read.time, 0.75);
            let untimed = read_ply(&bytes, 3, None, &limits()).unwrap();
            assert_eq!(untimed.time, 0.1);
        }
    }

    #[test]
    fn ply_reads_double_and_float_spellings() {
        let expected = vec![Vec3::new(0.1, 0.5, -2.0), Vec3::new(1.0 / 3.0, -0.25, 8.0)];
        let header = |format: &str| {
            vec![
                format!("format {format} 1.0"),
                "element vertex 2".to_string(),
                "property double x".to_string(),
                "property float64 y".to_string(),
                "property float32 z".to_string(),
            ]
        };
        let ascii_header = header("ascii");
        let ascii_lines: Vec<&str> = ascii_header.iter().map(String::as_str).collect();
        let text = format!("{} 0.5 -2\n{} -0.25 8\n", 0.1, 1.0 / 3.0);
        let read = read_ply(&ply(&ascii_lines, text.as_bytes()), 0, None, &limits()).unwrap();
        assert_eq!(read.points, expected);

        for big_endian in [false, true] {
            let lines = header(if big_endian {
                "binary_big_endian"
            } else {
                "binary_little_endian"
            });
            let lines: Vec<&str> = lines.iter().map(String::as_str).collect();
            let mut body = Vec::new();
            for p in &expected {
                if big_endian {
                    body.extend_from_slice(&p.x.to_be_bytes());
                    body.extend_from_slice(&p.y.to_be_bytes());
                    body.extend_from_slice(&(p.z as f32).to_be_bytes());
                } else {
                    body.extend_from_slice(&p.x.to_le_bytes());
                    body.extend_from_slice(&p.y.to_le_bytes());
                    body.extend_from_slice(&(p.z as f32).to_le_bytes());
                }
            }
            let read = read_ply(&ply(&lines, &body), 0, None, &limits()).unwrap();
            assert_eq!(read.points, expected, "big endian: {big_endian}");
        }

        // `float` spelling, properties in another order.
        let lines = [
            "format binary_little_endian 1.0",
            "element vertex 1",
            "property float z",
            "property float y",
            "property float x",
        ];
        let body: Vec<u8> = [3.0f32, 2.0, 1.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let read = read_ply(&ply(&lines, &body), 0, None, &limits()).unwrap();
        assert_eq!(read.points, vec![Vec3::new(1.0, 2.0, 3.0)]);
    }

    #[test]
    fn ply_ignores_extra_properties_and_elements() {
        // ASCII: normals, a colour, a list inside the vertex, a face element after it.
        let lines = [
            "format ascii 1.0",
            "comment made by hand",
            "obj_info scanner 7",
            "element vertex 3",
            "property float nx",
            "property float x",
            "property uchar red",
            "property list uchar int tags",
            "property float y",
            "property float z",
            "element face 1",
            "property list uchar uint vertex_indices",
        ];
        let body = b"0 1 255 2 7 8 2 3\n0 4 0 0 5 6\n1 7 1 1 9 8 9\n3 0 1 2\n";
        let read = read_ply(&ply(&lines, body), 0, None, &limits()).unwrap();
        assert_eq!(
            read.points,
            vec![
                Vec3::new(1.0, 2.0, 3.0),
                Vec3::new(4.0, 5.0, 6.0),
                Vec3::new(7.0, 8.0, 9.0)
            ]
        );

        // Binary: an element with a list before the vertex element, an empty element, and
        // extra scalar properties of every size.
        let lines = [
            "format binary_big_endian 1.0",
            "element face 2",
            "property list uchar int vertex_indices",
            "element marker 5",
            "element vertex 2",
            "property uchar label",
            "property double x",
            "property short s",
            "property double y",
            "property int i",
            "property double z",
            "property float confidence",
        ];
        let mut body = vec![3u8];
        body.extend([0i32, 1, 2].iter().flat_map(|v| v.to_be_bytes()));
        body.push(0);
        for p in [[1.5f64, 2.5, 3.5], [-1.0, -2.0, -3.0]] {
            body.push(9);
            body.extend_from_slice(&p[0].to_be_bytes());
            body.extend_from_slice(&7i16.to_be_bytes());
            body.extend_from_slice(&p[1].to_be_bytes());
            body.extend_from_slice(&(-5i32).to_be_bytes());
            body.extend_from_slice(&p[2].to_be_bytes());
            body.extend_from_slice(&0.5f32.to_be_bytes());
        }
        let read = read_ply(&ply(&lines, &body), 0, None, &limits()).unwrap();
        assert_eq!(
            read.points,
            vec![Vec3::new(1.5, 2.5, 3.5), Vec3::new(-1.0, -2.0, -3.0)]
        );
    }

    #[test]
    fn ply_ascii_without_final_newline_and_with_crlf() {
        let bytes =
            b"ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nend_header\r\n1 2 3\r\n4\t5  6";
        let read = read_ply(bytes, 0, None, &limits()).unwrap();
        assert_eq!(
            read.points,
            vec![Vec3::new(1.0, 2.0, 3.0), Vec3::new(4.0, 5.0, 6.0)]
        );
    }

    #[test]
    fn raw_f32_round_trips() {
        let original = sample();
        let bytes: Vec<u8> = original
            .points
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .flat_map(f32::to_le_bytes)
            .collect();
        let read = read_raw_f32(&bytes, 2, Some(1.5), &limits()).unwrap();
        assert_eq!(read.points, rounded(&original));
        assert_eq!(read.time, 1.5);
        assert_eq!(
            read_raw_f32(&bytes, 2, None, &limits()).unwrap().time,
            2.0 / 30.0
        );
    }

    #[test]
    fn reads_a_frame_of_exactly_the_point_limit_in_every_format() {
        let limits = limits();
        let n = limits.max_points_per_frame;
        let full = Frame {
            time: 0.0,
            points: (0..n)
                .map(|i| Vec3::new(i as f64 * 0.5, -(i as f64), 0.25))
                .collect(),
        };
        for encoding in [
            PlyEncoding::Ascii,
            PlyEncoding::BinaryLittleEndian,
            PlyEncoding::BinaryBigEndian,
        ] {
            let read = read_ply(&write_ply(&full, encoding), 0, None, &limits).unwrap();
            assert_eq!(read.points, rounded(&full), "{encoding:?}");
        }
        let sequence = Sequence {
            name: None,
            frames: vec![full.clone()],
        };
        let read = read_sequence_json(&write_sequence_json(&sequence), &limits).unwrap();
        assert_eq!(read, sequence);
        let raw: Vec<u8> = full
            .points
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .flat_map(f32::to_le_bytes)
            .collect();
        assert_eq!(
            read_raw_f32(&raw, 0, None, &limits).unwrap().points,
            full.points
        );
    }

    // ---- refusals -------------------------------------------------------------------

    #[test]
    fn refuses_non_finite_coordinates() {
        let json =
            br#"{"frames": [{"points": [[0, 0, 0]]}, {"points": [[0, 0, 0], [1, 1e999, 2]]}]}"#;
        let error = read_sequence_json(json, &limits()).unwrap_err();
        assert_refusal(&error, 1, &["points[1][1]", "out of range"]);
        let error = read_frame_json(br#"{"points": [[-1e400, 0, 0]]}"#, 5, &limits()).unwrap_err();
        assert_refusal(&error, 5, &["points[0][0]"]);

        let lines = [
            "format ascii 1.0",
            "element vertex 3",
            "property float x",
            "property float y",
            "property float z",
        ];
        for bad in ["nan", "inf", "-inf", "1e39"] {
            let body = format!("0 0 0\n1 1 1\n2 {bad} 2\n");
            let error = read_ply(&ply(&lines, body.as_bytes()), 7, None, &limits()).unwrap_err();
            assert_refusal(&error, 7, &["point 2", "coordinate y", "finite"]);
        }
        let mut frame = sample();
        frame.points[1].z = f64::NAN;
        for encoding in [
            PlyEncoding::BinaryLittleEndian,
            PlyEncoding::BinaryBigEndian,
        ] {
            let error = read_ply(&write_ply(&frame, encoding), 3, None, &limits()).unwrap_err();
            assert_refusal(&error, 3, &["point 1", "coordinate z", "NaN"]);
        }

        let mut raw: Vec<u8> = [0.0f32; 6].iter().flat_map(|v| v.to_le_bytes()).collect();
        raw.extend(f32::INFINITY.to_le_bytes());
        raw.extend([0u8; 8]);
        let error = read_raw_f32(&raw, 9, None, &limits()).unwrap_err();
        assert_refusal(&error, 9, &["point 2", "coordinate x", "inf"]);
    }

    #[test]
    fn refuses_points_that_are_not_three_numbers() {
        let cases: [(&str, &str); 6] = [
            (
                r#"[[1, 2, 3], [1, 2]]"#,
                "points[1]: the point has 2 numbers",
            ),
            (r#"[[1, 2, 3], [1]]"#, "points[1]: the point has 1 number;"),
            (r#"[[1, 2, 3], []]"#, "points[1]: the point has 0 numbers"),
            (
                r#"[[1, 2, 3], [1, 2, 3, 4]]"#,
                "points[1]: the point has more than 3",
            ),
            (r#"[[1, 2, 3], [1, 2, "3"]]"#, "points[1][2]: invalid value"),
            (r#"[[1, 2, 3], 5]"#, "points[1]: invalid value"),
        ];
        for (points, expected) in cases {
            let text = format!(r#"{{"points": {points}}}"#);
            let error = read_frame_json(text.as_bytes(), 2, &limits()).unwrap_err();
            assert_refusal(&error, 2, &[expected]);
        }
    }

    #[test]
    fn refuses_empty_frames() {
        let error = read_frame_json(br#"{"points": []}"#, 1, &limits()).unwrap_err();
        assert_refusal(&error, 1, &["no points"]);
        let json = br#"{"frames": [{"points": [[1, 2, 3]]}, {"points": []}]}"#;
        assert_refusal(
            &read_sequence_json(json, &limits()).unwrap_err(),
            1,
            &["no points"],
        );
        let empty = frame(0.0, &[]);
        let error = read_ply(&write_ply(&empty, PlyEncoding::Ascii), 4, None, &limits());
        assert_refusal(&error.unwrap_err(), 4, &["no points"]);
        assert_refusal(
            &read_raw_f32(&[], 6, None, &limits()).unwrap_err(),
            6,
            &["no points"],
        );
    }

    #[test]
    fn refuses_malformed_json_naming_frame_line_and_column() {
        let json = b"{\"frames\": [\n  {\"points\": [[1, 2, 3]]},\n  {\"points\": [[1, 2, 3] [4, 5, 6]]}\n]}";
        let error = read_sequence_json(json, &limits()).unwrap_err();
        assert_refusal(
            &error,
            1,
            &["points[1]", "malformed JSON", "line 3 column 25"],
        );

        let error = read_frame_json(b"{\"points\": [[1, 2, 3]]", 8, &limits()).unwrap_err();
        assert_refusal(&error, 8, &["ends early", "line 1"]);
        let error = read_frame_json(b"{\"points\": [[1, 2, 3]]} x", 8, &limits()).unwrap_err();
        assert_refusal(&error, 8, &["trailing characters"]);
        let error = read_frame_json(b"[1, 2, 3]", 8, &limits()).unwrap_err();
        assert_refusal(&error, 8, &["expected a frame object"]);

        let error = read_sequence_json(b"{\"name\": 5, \"frames\": []}", &limits()).unwrap_err();
        assert_eq!(error.location, "name");
        let error = read_sequence_json(br#"{"name": "x"}"#, &limits()).unwrap_err();
        assert!(
            error.to_string().contains("missing field `frames`"),
            "{error}"
        );
        let error = read_sequence_json(br#"{"frames": []}"#, &limits()).unwrap_err();
        assert!(error.to_string().contains("no frames"), "{error}");
        let error = read_frame_json(br#"{"time": 1}"#, 3, &limits()).unwrap_err();
        assert_refusal(&error, 3, &["missing field `points`"]);
    }

    #[test]
    fn refuses_malformed_ply() {
        let xyz = |format: &str, count: usize, x_type: &str| {
            vec![
                format!("format {format} 1.0"),
                format!("element vertex {count}"),
                format!("property {x_type} x"),
                "property float y".to_string(),
                "property float z".to_string(),
            ]
        };
        let lines = |v: &[String]| v.iter().map(String::as_str).collect::<Vec<_>>().join("\n");
        let make = |header: &[String], body: &[u8]| {
            let mut out = format!("ply\n{}\nend_header\n", lines(header)).into_bytes();
            out.extend_from_slice(body);
            out
        };

        let cases: Vec<(Vec<u8>, &[&str])> = vec![
            (
                b"not a ply file".to_vec(),
                &["header", "malformed PLY header"],
            ),
            (
                b"ply\nformat ascii 1.0\nelement vertex 1\n".to_vec(),
                &["header", "malformed PLY header"],
            ),
            (
                b"ply\nformat utf16 1.0\nend_header\n".to_vec(),
                &["header", "Unknown format"],
            ),
            (
                make(&xyz("ascii", 1, "uchar"), b"1 2 3\n"),
                &["header", "`x`", "uint8"],
            ),
            (
                make(&xyz("ascii", 1, "list uchar float"), b"1 2 3 4\n"),
                &["`x`", "list"],
            ),
            (
                make(&xyz("ascii", 1, "float")[..4], b"1 2\n"),
                &["no `z` property"],
            ),
            (
                make(
                    &[xyz("ascii", 1, "float"), vec!["property double x".into()]].concat(),
                    b"1 2 3 4\n",
                ),
                &["`x` twice"],
            ),
            (
                b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n"
                    .to_vec(),
                &["no `vertex` element"],
            ),
            (
                make(&xyz("ascii", 2, "float"), b"1 2 3\n4 five 6\n"),
                &["point 1", "malformed PLY body"],
            ),
            (
                make(&xyz("binary_little_endian", 2, "float"), &[0u8; 12 + 11]),
                &["header", "at least 24 bytes", "only 23 bytes"],
            ),
        ];
        for (bytes, parts) in cases {
            let error = read_ply(&bytes, 5, None, &limits()).unwrap_err();
            assert_refusal(&error, 5, parts);
        }

        // A list before the vertices that runs past the body: the row is named.
        let header = [
            "format binary_little_endian 1.0",
            "element face 1",
            "property list uint uchar vertex_indices",
            "element vertex 1",
            "property float x",
            "property float y",
            "property float z",
        ];
        let mut body = 200u32.to_le_bytes().to_vec();
        body.extend([0u8; 12]);
        let error = read_ply(&ply(&header, &body), 5, None, &limits()).unwrap_err();
        assert_refusal(&error, 5, &["element `face` row 0", "ends early"]);
    }

    #[test]
    fn refuses_too_many_points() {
        let small = Limits {
            max_points_per_frame: 2,
            ..Limits::default()
        };
        let json = br#"{"points": [[1, 2, 3], [4, 5, 6], [7, 8, 9]]}"#;
        let error = read_frame_json(json, 3, &small).unwrap_err();
        assert_refusal(
            &error,
            3,
            &["points[2]", "more than 2 points", "limit is 2"],
        );
        let json = br#"{"frames": [{"points": [[1, 2, 3]]}, {"points": [[1, 2, 3], [4, 5, 6], [7, 8, 9]]}]}"#;
        assert_refusal(
            &read_sequence_json(json, &small).unwrap_err(),
            1,
            &["points[2]"],
        );
        // Exactly at the limit is fine.
        let json = br#"{"points": [[1, 2, 3], [4, 5, 6]]}"#;
        assert_eq!(read_frame_json(json, 3, &small).unwrap().points.len(), 2);

        let three = sample();
        let ply_bytes = write_ply(&three, PlyEncoding::BinaryLittleEndian);
        let error = read_ply(&ply_bytes, 4, None, &small).unwrap_err();
        assert_refusal(&error, 4, &["header", "3 points", "limit is 2"]);
        let raw = vec![0u8; 36];
        assert_refusal(
            &read_raw_f32(&raw, 6, None, &small).unwrap_err(),
            6,
            &["3 points"],
        );
    }

    #[test]
    fn refuses_huge_announced_vertex_count_before_allocating() {
        let unlimited = Limits {
            max_points_per_frame: usize::MAX,
            ..Limits::default()
        };
        for format in ["ascii", "binary_little_endian", "binary_big_endian"] {
            let header = format!(
                "format {format} 1.0\nelement vertex 1000000000\nproperty double x\n\
                 property double y\nproperty double z"
            );
            let bytes = ply(&[header.as_str()], &[b'1'; 100]);
            let error = read_ply(&bytes, 2, None, &unlimited).unwrap_err();
            assert_refusal(
                &error,
                2,
                &["header", "1000000000 vertices", "only 100 bytes"],
            );
            let error = read_ply(&bytes, 2, None, &limits()).unwrap_err();
            assert_refusal(&error, 2, &["limit is 100000"]);
        }
        // Counts whose byte size overflows.
        let header = format!(
            "format binary_little_endian 1.0\nelement face {}\nproperty double a\n\
             element vertex 1\nproperty float x\nproperty float y\nproperty float z",
            usize::MAX
        );
        let error = read_ply(&ply(&[header.as_str()], &[0; 12]), 2, None, &unlimited);
        assert_refusal(&error.unwrap_err(), 2, &["after other elements", "2^64"]);
    }

    #[test]
    fn refuses_too_many_frames() {
        let two = Limits {
            max_frames: 2,
            ..Limits::default()
        };
        let frame = r#"{"points": [[1, 2, 3]]}"#;
        let json = format!(r#"{{"frames": [{frame}, {frame}, {frame}]}}"#);
        let error = read_sequence_json(json.as_bytes(), &two).unwrap_err();
        assert_refusal(&error, 2, &["more than 2 frames"]);
        let json = format!(r#"{{"frames": [{frame}, {frame}]}}"#);
        assert_eq!(
            read_sequence_json(json.as_bytes(), &two)
                .unwrap()
                .frames
                .len(),
            2
        );
    }

    #[test]
    fn refuses_bad_times() {
        let error = read_frame_json(br#"{"time": -0.5, "points": [[1, 2, 3]]}"#, 4, &limits());
        assert_refusal(&error.unwrap_err(), 4, &["time", "-0.5", "non-negative"]);
        let error = read_frame_json(br#"{"time": 1e999, "points": [[1, 2, 3]]}"#, 4, &limits());
        assert_refusal(&error.unwrap_err(), 4, &["time", "out of range"]);
        let error = read_frame_json(br#"{"time": "soon", "points": [[1, 2, 3]]}"#, 4, &limits());
        assert_refusal(&error.unwrap_err(), 4, &["time", "invalid value"]);
        let ply_bytes = write_ply(&sample(), PlyEncoding::Ascii);
        for bad in [f64::NAN, f64::INFINITY, -1.0] {
            let error = read_ply(&ply_bytes, 3, Some(bad), &limits()).unwrap_err();
            assert_refusal(&error, 3, &["time", "non-negative"]);
            let error = read_raw_f32(&[0; 12], 3, Some(bad), &limits()).unwrap_err();
            assert_refusal(&error, 3, &["time", "non-negative"]);
        }
    }

    #[test]
    fn refuses_times_not_strictly_increasing() {
        let json = br#"{"frames": [
            {"time": 0, "points": [[1, 2, 3]]},
            {"time": 0.5, "points": [[1, 2, 3]]},
            {"time": 0.5, "points": [[1, 2, 3]]}]}"#;
        let error = read_sequence_json(json, &limits()).unwrap_err();
        assert_refusal(
            &error,
            2,
            &["time", "0.5 s is not after frame 1's time 0.5 s"],
        );
        // An explicit time earlier than a defaulted one.
        let json = br#"{"frames": [{"points": [[1, 2, 3]]}, {"points": [[1, 2, 3]]},
            {"time": 0.01, "points": [[1, 2, 3]]}]}"#;
        assert_refusal(
            &read_sequence_json(json, &limits()).unwrap_err(),
            2,
            &["time"],
        );
        let frames = [frame(1.0, &[[0.0; 3]]), frame(0.5, &[[0.0; 3]])];
        assert_refusal(
            &check_times(&frames).unwrap_err(),
            1,
            &["strictly increase"],
        );
    }

    #[test]
    fn refuses_unknown_and_duplicate_fields() {
        let error = read_sequence_json(br#"{"frames": [], "fps": 30}"#, &limits()).unwrap_err();
        assert_eq!(error.frame, None);
        assert!(
            error.to_string().contains("unknown top-level field `fps`"),
            "{error}"
        );
        let json = br#"{"frames": [{"points": [[1, 2, 3]]}, {"point": [[1, 2, 3]]}]}"#;
        let error = read_sequence_json(json, &limits()).unwrap_err();
        assert_refusal(&error, 1, &["field `point`", "unknown field"]);
        let error = read_frame_json(br#"{"points": [[1, 2, 3]], "colour": 1}"#, 7, &limits());
        assert_refusal(&error.unwrap_err(), 7, &["field `colour`"]);
        let error = read_frame_json(br#"{"time": 1, "time": 2, "points": []}"#, 7, &limits());
        assert_refusal(&error.unwrap_err(), 7, &["field `time`", "duplicate"]);
        let error = read_sequence_json(br#"{"name": "a", "name": "b"}"#, &limits()).unwrap_err();
        assert!(
            error.to_string().contains("duplicate field `name`"),
            "{error}"
        );
    }

    #[test]
    fn refuses_empty_and_non_utf8_bodies() {
        let error = read_sequence_json(b"", &limits()).unwrap_err();
        assert!(error.to_string().contains("the body is empty"), "{error}");
        let error = read_sequence_json(b" \n\t", &limits()).unwrap_err();
        assert!(error.to_string().contains("the body is empty"), "{error}");
        let error = read_frame_json(b"", 2, &limits()).unwrap_err();
        assert_refusal(&error, 2, &["the body is empty"]);
        let error = read_frame_json(b"{\"points\": \xff}", 2, &limits()).unwrap_err();
        assert_refusal(&error, 2, &["not UTF-8", "offset 11"]);
        let error = read_ply(b"", 2, None, &limits()).unwrap_err();
        assert_refusal(&error, 2, &["the body is empty"]);
    }

    #[test]
    fn refuses_raw_length_not_multiple_of_12() {
        let error = read_raw_f32(&[0; 25], 4, None, &limits()).unwrap_err();
        assert_refusal(&error, 4, &["25 bytes", "not a multiple of 12"]);
    }

    #[test]
    fn truncated_inputs_are_refused_without_panicking() {
        let sequence = Sequence {
            name: Some("cut".to_string()),
            frames: vec![sample(), frame(0.5, &[[1.0, 2.0, 3.0]])],
        };
        let json = write_sequence_json(&sequence);
        for end in 0..json.len() {
            assert!(
                read_sequence_json(&json[..end], &limits()).is_err(),
                "{end}"
            );
        }
        for encoding in [
            PlyEncoding::Ascii,
            PlyEncoding::BinaryLittleEndian,
            PlyEncoding::BinaryBigEndian,
        ] {
            let bytes = write_ply(&sample(), encoding);
            for end in 0..bytes.len() {
                let cut = read_ply(&bytes[..end], 0, None, &limits());
                // An ASCII file cut inside its last number still parses (to a shorter
                // number); everything else must be refused.
                let ascii_tail = encoding == PlyEncoding::Ascii
                    && end > 0
                    && !bytes[end - 1].is_ascii_whitespace()
                    && bytes[end..]
                        .iter()
                        .filter(|b| b.is_ascii_whitespace())
                        .count()
                        == 1;
                assert!(cut.is_err() || ascii_tail, "{encoding:?} cut at {end}");
            }
        }
    }
}
