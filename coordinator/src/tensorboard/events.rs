//! The writer of TensorBoard event files, scalars only.
//!
//! An event file is a sequence of TFRecords, each holding one serialized `tensorboard.Event`
//! protobuf. We encode the handful of protobuf fields we need by hand instead of pulling in a
//! protobuf crate. Field numbers come from `tensorflow/core/util/event.proto` and
//! `tensorflow/core/framework/summary.proto`:
//!
//! ```text
//! Event         { double wall_time = 1; int64 step = 2;
//!                 oneof what { string file_version = 3; Summary summary = 5; ... } }
//! Summary       { repeated Value value = 1; }
//! Summary.Value { string tag = 1; oneof value { float simple_value = 2; ... } }
//! ```
//!
//! The bytes are exactly what protobuf's canonical serializer emits (fields in number order,
//! proto3 defaults of `wall_time`/`step`/`tag` omitted), so a decode/re-encode round trip in
//! Python reproduces them.
//!
//! Non-finite values (NaN, +inf, -inf) are written as they are: `simple_value` is a plain IEEE
//! float and TensorBoard reads and plots them (NaN shows as a gap/marker).

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

/// One scalar data point, as TensorBoard shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct Scalar {
    /// The series' name, e.g. `train/lr`.
    pub tag: String,
    /// The x axis: training steps.
    pub step: i64,
    /// Seconds since the Unix epoch (TensorBoard's "relative" and "wall" axes use it).
    pub wall_time: f64,
    /// The y axis.
    pub value: f32,
}

/// The version string TensorBoard expects in the first event of a file. Version 2 matters:
/// without it TensorBoard's accumulator falls back to purging data whenever a step goes
/// backwards.
pub const FILE_VERSION: &str = "brain.Event:2";

/// Current time as seconds since the Unix epoch, the unit of `wall_time`.
pub fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// TFRecord's masked CRC32C. The mask exists so that CRCs of data which itself contains CRCs
/// stay well distributed; TensorBoard rejects records whose checksums don't match.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    mask(crc32c::crc32c(data))
}

fn mask(crc: u32) -> u32 {
    // ((crc >> 15) | (crc << 17)) is a rotation by 15 bits.
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Wraps `data` in TFRecord framing: u64 LE length, masked CRC of those 8 bytes, data, masked
/// CRC of the data.
pub fn frame_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// The framed first record of every event file: an Event carrying only `file_version`.
pub fn encode_file_version(wall_time: f64) -> Vec<u8> {
    let mut event = event_header(wall_time, 0);
    put_bytes(&mut event, 3, FILE_VERSION.as_bytes());
    frame_record(&event)
}

/// One framed record holding one Event with one Summary value per `(tag, value)`, all at the
/// same step and wall time (TensorBoard treats them as separate scalars).
pub fn encode_scalars(step: i64, wall_time: f64, values: &[(&str, f32)]) -> Vec<u8> {
    let mut summary = Vec::new();
    for &(tag, value) in values {
        let mut v = Vec::new();
        if !tag.is_empty() {
            put_bytes(&mut v, 1, tag.as_bytes());
        }
        // Always written, even for 0.0: simple_value sits in a oneof, so its presence is what
        // tells the reader this Value is a scalar at all.
        put_key(&mut v, 2, WIRE_FIXED32);
        v.extend_from_slice(&value.to_le_bytes());
        put_bytes(&mut summary, 1, &v);
    }
    let mut event = event_header(wall_time, step);
    put_bytes(&mut event, 5, &summary);
    frame_record(&event)
}

/// Framed record for a single [`Scalar`].
pub fn encode_scalar(s: &Scalar) -> Vec<u8> {
    encode_scalars(s.step, s.wall_time, &[(&s.tag, s.value)])
}

const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

/// Event fields 1 and 2. Like proto3's serializer we skip them when zero (the reader's default),
/// so our bytes equal the canonical encoding.
fn event_header(wall_time: f64, step: i64) -> Vec<u8> {
    let mut out = Vec::new();
    if wall_time.to_bits() != 0 {
        put_key(&mut out, 1, WIRE_FIXED64);
        out.extend_from_slice(&wall_time.to_le_bytes());
    }
    if step != 0 {
        put_key(&mut out, 2, WIRE_VARINT);
        // int64 (not sint64): negatives are two's complement, hence always 10 bytes.
        put_varint(&mut out, step as u64);
    }
    out
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire_type: u8) {
    put_varint(out, (u64::from(field) << 3) | u64::from(wire_type));
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, WIRE_LEN);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// Appends events to one new file in a run directory. Writes are buffered: call
/// [`EventWriter::flush`] to make them visible to a running TensorBoard (drop also flushes,
/// but ignores errors).
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

/// Distinguishes files created by one process within the same second.
static FILE_COUNTER: AtomicU64 = AtomicU64::new(0);

impl EventWriter {
    /// Creates `dir` (and parents) and a new file
    /// `events.out.tfevents.<secs>.<hostname>.<pid>.<n>` in it, then writes the file_version
    /// event. TensorBoard reads every file whose name contains "tfevents" and orders them by
    /// name, so the leading seconds keep files in time order. The file is opened with
    /// `create_new`, so an existing file is never overwritten.
    pub fn create(dir: &Path, wall_time: f64) -> io::Result<EventWriter> {
        fs::create_dir_all(dir).map_err(|e| with_path(e, dir))?;
        let secs = wall_time.floor() as i64;
        let host = hostname();
        let pid = std::process::id();
        loop {
            let n = FILE_COUNTER.fetch_add(1, Ordering::Relaxed);
            let path = dir.join(format!("events.out.tfevents.{secs}.{host}.{pid}.{n}"));
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => {
                    let mut w = EventWriter { path, out: BufWriter::new(file) };
                    w.write_record(&encode_file_version(wall_time))?;
                    return Ok(w);
                }
                // Another process with our pid (e.g. another container) got there first.
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(with_path(e, &path)),
            }
        }
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one scalar.
    pub fn write_scalar(&mut self, s: &Scalar) -> io::Result<()> {
        self.write_record(&encode_scalar(s))
    }

    /// Several tags at one step in a single event (smaller than one event per tag).
    pub fn write_scalars(
        &mut self,
        step: i64,
        wall_time: f64,
        values: &[(&str, f32)],
    ) -> io::Result<()> {
        self.write_record(&encode_scalars(step, wall_time, values))
    }

    /// Writes the buffered events to the file.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush().map_err(|e| with_path(e, &self.path))
    }

    fn write_record(&mut self, record: &[u8]) -> io::Result<()> {
        self.out.write_all(record).map_err(|e| with_path(e, &self.path))
    }
}

fn with_path(e: io::Error, path: &Path) -> io::Error {
    io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

/// Host name for the file name, restricted to characters that are safe in a file name.
fn hostname() -> String {
    let raw = fs::read_to_string("/etc/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()))
        .unwrap_or_else(|| "localhost".to_string());
    raw.chars()
        .map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn varint(v: u64) -> Vec<u8> {
        let mut out = Vec::new();
        put_varint(&mut out, v);
        out
    }

    /// Walks TFRecord framing, checking both CRCs; returns the payloads.
    pub(crate) fn parse_records(mut bytes: &[u8]) -> Result<Vec<Vec<u8>>, String> {
        let mut records = Vec::new();
        while !bytes.is_empty() {
            if bytes.len() < 12 {
                return Err(format!("truncated header: {} bytes left", bytes.len()));
            }
            let (len_bytes, rest) = bytes.split_at(8);
            let len_crc = u32::from_le_bytes(rest[..4].try_into().unwrap());
            if len_crc != masked_crc32c(len_bytes) {
                return Err("length crc mismatch".into());
            }
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            let rest = &rest[4..];
            if rest.len() < len + 4 {
                return Err("truncated data".into());
            }
            let (data, rest) = rest.split_at(len);
            let data_crc = u32::from_le_bytes(rest[..4].try_into().unwrap());
            if data_crc != masked_crc32c(data) {
                return Err("data crc mismatch".into());
            }
            records.push(data.to_vec());
            bytes = &rest[4..];
        }
        Ok(records)
    }

    #[test]
    fn crc32c_and_mask() {
        // The standard CRC-32C check value.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // By hand: 0xE3069283 >> 15 = 0x0001C60D; (0xE3069283 & 0x7FFF) << 17 = 0x1283 << 17
        // = 0x25060000; OR = 0x2507C60D; + 0xA282EAD8 = 0xC78AB0E5 (no carry out).
        // TensorBoard's Python masked_crc32c(b"123456789") gives the same.
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
        // Edge cases of the formula: the addition must wrap.
        assert_eq!(mask(0), 0xA282_EAD8);
        assert_eq!(mask(0xFFFF_FFFF), 0xA282_EAD7);
        // A single bit moves from position 15 to 0 and from 0 to 17.
        assert_eq!(mask(1 << 15), 1u32.wrapping_add(0xA282_EAD8));
        assert_eq!(mask(1), (1u32 << 17).wrapping_add(0xA282_EAD8));
    }

    #[test]
    fn varints() {
        assert_eq!(varint(0), [0x00]);
        assert_eq!(varint(1), [0x01]);
        assert_eq!(varint(127), [0x7F]);
        assert_eq!(varint(128), [0x80, 0x01]);
        assert_eq!(varint(300), [0xAC, 0x02]);
        // int64 -1 is encoded as its two's complement u64: ten bytes.
        let minus_one = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x01];
        assert_eq!(varint(-1i64 as u64), minus_one);
        assert_eq!(varint(u64::MAX), minus_one);
        let min = [0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x01];
        assert_eq!(varint(i64::MIN as u64), min);
    }

    #[test]
    fn scalar_record_bytes() {
        let got =
            encode_scalar(&Scalar { tag: "loss".into(), step: 3, wall_time: 1.5, value: 0.25 });
        #[rustfmt::skip]
        let want: &[u8] = &[
            // Framing: data length 26, u64 LE.
            0x1A, 0, 0, 0, 0, 0, 0, 0,
            // Masked CRC32C of the 8 length bytes (checked against TensorBoard's Python).
            0x12, 0x9B, 0xD8, 0x2D,
            // Event.wall_time: key (1 << 3 | 1) = 0x09, then 1.5f64 = 0x3FF8000000000000 LE.
            0x09, 0, 0, 0, 0, 0, 0, 0xF8, 0x3F,
            // Event.step: key (2 << 3 | 0) = 0x10, varint 3.
            0x10, 0x03,
            // Event.summary: key (5 << 3 | 2) = 0x2A, length 13.
            0x2A, 0x0D,
            // Summary.value: key (1 << 3 | 2) = 0x0A, length 11.
            0x0A, 0x0B,
            // Value.tag: key 0x0A, length 4, "loss".
            0x0A, 0x04, b'l', b'o', b's', b's',
            // Value.simple_value: key (2 << 3 | 5) = 0x15, 0.25f32 = 0x3E800000 LE.
            0x15, 0x00, 0x00, 0x80, 0x3E,
            // Masked CRC32C of the 26 data bytes (checked against TensorBoard's Python).
            0xD0, 0x54, 0xB2, 0x55,
        ];
        assert_eq!(got, want);
        assert_eq!(parse_records(&got).unwrap(), [&want[12..38]]);
    }

    #[test]
    fn file_version_record_bytes() {
        #[rustfmt::skip]
        let want: &[u8] = &[
            // Length 24, then its masked CRC.
            0x18, 0, 0, 0, 0, 0, 0, 0,
            0xA3, 0x7F, 0x4B, 0x22,
            // Event.wall_time = 1.5.
            0x09, 0, 0, 0, 0, 0, 0, 0xF8, 0x3F,
            // No step (0 is the default). Event.file_version: key (3 << 3 | 2) = 0x1A, len 13.
            0x1A, 0x0D,
            b'b', b'r', b'a', b'i', b'n', b'.', b'E', b'v', b'e', b'n', b't', b':', b'2',
            // Masked CRC of the data.
            0x2A, 0x28, 0x64, 0x6C,
        ];
        assert_eq!(encode_file_version(1.5), want);
    }

    #[test]
    fn zero_value_and_negative_step() {
        let rec = encode_scalars(-1, 0.0, &[("a", 0.0), ("b", f32::NAN)]);
        let data = &parse_records(&rec).unwrap()[0];
        #[rustfmt::skip]
        let want: &[u8] = &[
            // No wall_time (0.0 is the default). Step -1: ten-byte varint.
            0x10, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x01,
            // Summary of two values, 8 bytes each.
            0x2A, 0x14,
            // tag "a", simple_value 0.0 written anyway (oneof presence).
            0x0A, 0x08, 0x0A, 0x01, b'a', 0x15, 0x00, 0x00, 0x00, 0x00,
            // tag "b", simple_value NaN = 0x7FC00000 LE, written as is.
            0x0A, 0x08, 0x0A, 0x01, b'b', 0x15, 0x00, 0x00, 0xC0, 0x7F,
        ];
        assert_eq!(data, want);
    }

    #[test]
    fn parser_rejects_corruption() {
        let good = encode_scalars(7, 2.0, &[("x", 1.0)]);
        for i in 0..good.len() {
            let mut bad = good.clone();
            bad[i] ^= 0x01;
            assert!(parse_records(&bad).is_err(), "flipping byte {i} went unnoticed");
        }
    }

    #[test]
    fn writer_file_name_and_contents() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run/nested");
        let wall = 1_700_000_000.75;
        let mut a = EventWriter::create(&dir, wall).unwrap();
        let mut b = EventWriter::create(&dir, wall).unwrap();
        assert_ne!(a.path(), b.path());
        let prefix =
            format!("events.out.tfevents.1700000000.{}.{}.", hostname(), std::process::id());
        for w in [&a, &b] {
            let name = w.path().file_name().unwrap().to_str().unwrap();
            assert!(name.starts_with(&prefix), "{name} lacks prefix {prefix}");
            assert_eq!(w.path().parent().unwrap(), dir);
        }

        let s = Scalar { tag: "loss".into(), step: 3, wall_time: wall + 1.0, value: 0.5 };
        a.write_scalar(&s).unwrap();
        a.write_scalars(4, wall + 2.0, &[("loss", 0.4), ("acc", f32::INFINITY)]).unwrap();
        a.flush().unwrap();
        b.flush().unwrap();

        let records = parse_records(&fs::read(a.path()).unwrap()).unwrap();
        let expect = [
            encode_file_version(wall),
            encode_scalar(&s),
            encode_scalars(4, wall + 2.0, &[("loss", 0.4), ("acc", f32::INFINITY)]),
        ];
        let expect: Vec<Vec<u8>> = expect.iter().map(|r| r[12..r.len() - 4].to_vec()).collect();
        assert_eq!(records, expect);
        let records_b = parse_records(&fs::read(b.path()).unwrap()).unwrap();
        assert_eq!(records_b, expect[..1]);
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 2);
    }

    #[test]
    fn error_names_the_path() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let blocker = dir.join("not-a-dir");
        fs::write(&blocker, b"").unwrap();
        let err = EventWriter::create(&blocker.join("run"), 0.0).err().unwrap();
        assert!(err.to_string().contains("not-a-dir"), "{err}");
    }
}
