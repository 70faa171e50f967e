//! TensorBoard event files, written and read by our own code (no TensorFlow, no protobuf crate).
//!
//! An event file is a sequence of TFRecords:
//!
//! ```text
//! u64 length (little-endian) | u32 masked CRC32C of those 8 bytes | data | u32 masked CRC32C of data
//! ```
//!
//! where the mask is `((crc >> 15) | (crc << 17)) + 0xa282ead8`. Each record's data is a
//! `tensorflow.Event` protobuf; the first one carries `file_version = "brain.Event:2"`, the others a
//! `Summary` of `simple_value` scalars. Only the fields below are encoded; the reader skips any other
//! field, so it also reads files written by TensorFlow or PyTorch (scalars only).
//!
//! ```text
//! Event   { double wall_time = 1; int64 step = 2; string file_version = 3; Summary summary = 5; }
//! Summary { repeated Value value = 1; }
//! Value   { string tag = 1; float simple_value = 2; }
//! ```

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::status::unix_now;

/// The `file_version` TensorBoard expects in the first event of a file.
pub const FILE_VERSION: &str = "brain.Event:2";

/// Errors of writing or reading an event file; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum TbError {
    /// The file could not be created, written or read.
    #[error("TensorBoard event file {path}: {source}")]
    Io {
        /// The event file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The file ends inside a record (it may still be being written).
    #[error("TensorBoard event file {path}: truncated record at byte {offset}")]
    Truncated {
        /// The event file.
        path: PathBuf,
        /// Where the incomplete record starts.
        offset: u64,
    },
    /// A record's length or data does not match its masked CRC32C.
    #[error("TensorBoard event file {path}: bad CRC32C of the record {what} at byte {offset}")]
    BadCrc {
        /// The event file.
        path: PathBuf,
        /// `"length"` or `"data"`.
        what: &'static str,
        /// Where the record starts.
        offset: u64,
    },
    /// A record's data is not a valid Event protobuf.
    #[error("TensorBoard event file {path}: record at byte {offset} is not an Event: {reason}")]
    BadEvent {
        /// The event file.
        path: PathBuf,
        /// Where the record starts.
        offset: u64,
        /// What was wrong with it.
        reason: &'static str,
    },
}

/// One scalar of a summary.
#[derive(Clone, Debug, PartialEq)]
pub struct Scalar {
    /// TensorBoard tag, e.g. `"ppo/approx_kl"`.
    pub tag: String,
    /// The value (TensorBoard's `simple_value` is a 32-bit float).
    pub value: f32,
}

/// The parts of a `tensorflow.Event` this module knows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch.
    pub wall_time: f64,
    /// Global step (here: environment steps).
    pub step: i64,
    /// Set only in a file's first event.
    pub file_version: Option<String>,
    /// The summary's `simple_value` scalars (values of other kinds are skipped).
    pub scalars: Vec<Scalar>,
}

// ---------------------------------------------------------------------------------------------
// CRC32C (Castagnoli), reflected polynomial 0x82F63B78, table built at compile time.

const CRC32C_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0x82F6_3B78
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC32C (Castagnoli) of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c = CRC32C_TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// The masked CRC32C that TFRecords store.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

// ---------------------------------------------------------------------------------------------
// Protobuf encoding (the few wire types we need).

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// Encodes `event` as a `tensorflow.Event` protobuf.
pub fn encode_event(event: &Event) -> Vec<u8> {
    let mut out = Vec::with_capacity(32 + event.scalars.len() * 32);
    put_key(&mut out, 1, 1);
    out.extend_from_slice(&event.wall_time.to_le_bytes());
    if event.step != 0 {
        put_key(&mut out, 2, 0);
        // int64 is encoded as the two's-complement u64.
        put_varint(&mut out, event.step as u64);
    }
    if let Some(fv) = &event.file_version {
        put_bytes(&mut out, 3, fv.as_bytes());
    }
    if !event.scalars.is_empty() {
        let mut summary = Vec::new();
        let mut value = Vec::new();
        for s in &event.scalars {
            value.clear();
            put_bytes(&mut value, 1, s.tag.as_bytes());
            put_key(&mut value, 2, 5);
            value.extend_from_slice(&s.value.to_le_bytes());
            put_bytes(&mut summary, 1, &value);
        }
        put_bytes(&mut out, 5, &summary);
    }
    out
}

/// A bounds-checked protobuf reader that never panics on bad input.
struct Pb<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// A field's payload.
enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Bytes(&'a [u8]),
    Fixed32([u8; 4]),
}

impl<'a> Pb<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Pb { buf, pos: 0 }
    }

    fn varint(&mut self) -> Result<u64, &'static str> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.buf.get(self.pos).ok_or("truncated varint")?;
            self.pos += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint longer than 10 bytes")
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], &'static str> {
        let end = self.pos.checked_add(n).ok_or("length overflow")?;
        let s = self
            .buf
            .get(self.pos..end)
            .ok_or("field runs past the end")?;
        self.pos = end;
        Ok(s)
    }

    /// The next (field number, payload), or `None` at the end.
    fn next(&mut self) -> Result<Option<(u64, Field<'a>)>, &'static str> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = key >> 3;
        let payload = match key & 7 {
            0 => Field::Varint(self.varint()?),
            1 => Field::Fixed64(self.take(8)?.try_into().map_err(|_| "fixed64")?),
            2 => {
                let n = usize::try_from(self.varint()?).map_err(|_| "length overflow")?;
                Field::Bytes(self.take(n)?)
            }
            5 => Field::Fixed32(self.take(4)?.try_into().map_err(|_| "fixed32")?),
            _ => return Err("unsupported wire type"),
        };
        Ok(Some((field, payload)))
    }
}

/// Decodes a `tensorflow.Event` protobuf, keeping the fields of [`Event`] and skipping the rest.
pub fn decode_event(data: &[u8]) -> Result<Event, &'static str> {
    let mut ev = Event::default();
    let mut pb = Pb::new(data);
    while let Some((field, payload)) = pb.next()? {
        match (field, payload) {
            (1, Field::Fixed64(b)) => ev.wall_time = f64::from_le_bytes(b),
            (2, Field::Varint(v)) => ev.step = v as i64,
            (3, Field::Bytes(b)) => {
                ev.file_version =
                    Some(String::from_utf8(b.to_vec()).map_err(|_| "file_version is not UTF-8")?)
            }
            (5, Field::Bytes(b)) => decode_summary(b, &mut ev.scalars)?,
            (1 | 2 | 3 | 5, _) => return Err("known field with the wrong wire type"),
            _ => {}
        }
    }
    Ok(ev)
}

fn decode_summary(data: &[u8], out: &mut Vec<Scalar>) -> Result<(), &'static str> {
    let mut pb = Pb::new(data);
    while let Some((field, payload)) = pb.next()? {
        if let (1, Field::Bytes(value)) = (field, payload) {
            let mut tag = None;
            let mut simple = None;
            let mut v = Pb::new(value);
            while let Some((f, p)) = v.next()? {
                match (f, p) {
                    (1, Field::Bytes(b)) => {
                        tag = Some(String::from_utf8(b.to_vec()).map_err(|_| "tag is not UTF-8")?)
                    }
                    (2, Field::Fixed32(b)) => simple = Some(f32::from_le_bytes(b)),
                    _ => {}
                }
            }
            if let (Some(tag), Some(value)) = (tag, simple) {
                out.push(Scalar { tag, value });
            }
        }
    }
    Ok(())
}

/// Frames `data` as one TFRecord.
pub fn encode_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// Reads every event of the file at `path`, checking both CRCs of every record.
pub fn read_events(path: impl AsRef<Path>) -> Result<Vec<Event>, TbError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| TbError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut events = Vec::new();
    let mut pos = 0usize;
    while pos < bytes.len() {
        let offset = pos as u64;
        let truncated = || TbError::Truncated {
            path: path.to_owned(),
            offset,
        };
        let header = bytes.get(pos..pos + 12).ok_or_else(truncated)?;
        let (len_bytes, len_crc) = header.split_at(8);
        if masked_crc32c(len_bytes).to_le_bytes() != len_crc {
            return Err(TbError::BadCrc {
                path: path.to_owned(),
                what: "length",
                offset,
            });
        }
        let len = u64::from_le_bytes(len_bytes.try_into().map_err(|_| truncated())?);
        let len = usize::try_from(len).map_err(|_| truncated())?;
        let data_start = pos + 12;
        let data_end = data_start.checked_add(len).ok_or_else(truncated)?;
        let data = bytes.get(data_start..data_end).ok_or_else(truncated)?;
        let data_crc = bytes.get(data_end..data_end + 4).ok_or_else(truncated)?;
        if masked_crc32c(data).to_le_bytes() != data_crc {
            return Err(TbError::BadCrc {
                path: path.to_owned(),
                what: "data",
                offset,
            });
        }
        let event = decode_event(data).map_err(|reason| TbError::BadEvent {
            path: path.to_owned(),
            offset,
            reason,
        })?;
        events.push(event);
        pos = data_end + 4;
    }
    Ok(events)
}

/// Appends events to a new `events.out.tfevents.<secs>.<host>` file in a log directory.
#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    file: BufWriter<File>,
}

impl EventWriter {
    /// Creates a new event file in `dir` (created if missing) and writes its `file_version` event.
    ///
    /// The name is `events.out.tfevents.<secs>.<host>`; if that exists already (two writers in
    /// the same second), `.1`, `.2`, ... is appended rather than overwriting it.
    pub fn create(dir: impl AsRef<Path>) -> Result<EventWriter, TbError> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|source| TbError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let now = unix_now();
        let base = format!("events.out.tfevents.{}.{}", now as u64, hostname());
        let mut n = 0u32;
        let (path, file) = loop {
            let name = if n == 0 {
                base.clone()
            } else {
                format!("{base}.{n}")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(f) => break (path, f),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 1000 => n += 1,
                Err(source) => return Err(TbError::Io { path, source }),
            }
        };
        let mut w = EventWriter {
            path,
            file: BufWriter::new(file),
        };
        w.write_event(&Event {
            wall_time: now,
            step: 0,
            file_version: Some(FILE_VERSION.to_owned()),
            scalars: Vec::new(),
        })?;
        w.flush()?;
        Ok(w)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one event (buffered; see [`EventWriter::flush`]).
    ///
    /// Non-finite scalars (NaN, ±inf) are left out: TensorBoard would draw them as gaps at best
    /// and spoil a chart's axis range at worst, and "no value at this step" is what they mean
    /// (e.g. `min_flux` of an update in which no episode finished). An event whose scalars were
    /// all left out, and that carries nothing else, is not written at all.
    pub fn write_event(&mut self, event: &Event) -> Result<(), TbError> {
        let record = if event.scalars.iter().all(|s| s.value.is_finite()) {
            encode_record(&encode_event(event))
        } else {
            let kept = Event {
                scalars: event
                    .scalars
                    .iter()
                    .filter(|s| s.value.is_finite())
                    .cloned()
                    .collect(),
                ..event.clone()
            };
            if kept.scalars.is_empty() && kept.file_version.is_none() {
                return Ok(());
            }
            encode_record(&encode_event(&kept))
        };
        self.file.write_all(&record).map_err(|source| TbError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// Writes one event holding `scalars` at `step`, stamped with the current time. Values that
    /// are not finite as 32-bit floats (NaN, ±inf, or beyond `f32::MAX`) are skipped, as in
    /// [`EventWriter::write_event`].
    pub fn write_scalars(&mut self, step: i64, scalars: &[(&str, f64)]) -> Result<(), TbError> {
        let event = Event {
            wall_time: unix_now(),
            step,
            file_version: None,
            scalars: scalars
                .iter()
                .map(|&(tag, v)| Scalar {
                    tag: tag.to_owned(),
                    value: v as f32,
                })
                .collect(),
        };
        self.write_event(&event)
    }

    /// Flushes buffered events to the file, so a running TensorBoard sees them.
    pub fn flush(&mut self) -> Result<(), TbError> {
        self.file.flush().map_err(|source| TbError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

/// The host name for event-file names, restricted to `[A-Za-z0-9._-]`.
fn hostname() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let clean: String = raw
        .trim()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
        .collect();
    if clean.is_empty() {
        "localhost".to_owned()
    } else {
        clean
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_vectors() {
        // RFC 3720 B.4 and the usual check value.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    // The mask is spelled out as TensorFlow's record_writer.h writes it, independently of the code.
    #[allow(clippy::manual_rotate)]
    fn record_framing_matches_tensorflow() {
        // The masked CRC of an empty length field, as TensorFlow writes it for a 0-byte record.
        let rec = encode_record(b"");
        assert_eq!(rec.len(), 16);
        assert_eq!(&rec[..8], &[0u8; 8]);
        let crc = crc32c(&[0u8; 8]);
        let masked = ((crc >> 15) | (crc << 17)).wrapping_add(0xa282_ead8);
        assert_eq!(&rec[8..12], &masked.to_le_bytes());
    }

    #[test]
    fn event_round_trips() {
        let ev = Event {
            wall_time: 1_700_000_000.25,
            step: 123_456_789_012,
            file_version: None,
            scalars: vec![
                Scalar {
                    tag: "episode/mean_return".into(),
                    value: -3.5,
                },
                Scalar {
                    tag: "ppo/approx_kl".into(),
                    value: 0.0125,
                },
            ],
        };
        assert_eq!(decode_event(&encode_event(&ev)).unwrap(), ev);
        let neg = Event {
            step: -7,
            ..ev.clone()
        };
        assert_eq!(decode_event(&encode_event(&neg)).unwrap().step, -7);
    }

    #[test]
    fn decoder_rejects_garbage_without_panicking() {
        for data in [
            &[0x0a, 0xff][..],
            &[0x09, 1, 2],
            &[0xff; 12],
            &[0x2a, 0x05, 0x0a, 0x10],
            &[0x0f],
        ] {
            assert!(decode_event(data).is_err(), "{data:?}");
        }
    }

    #[test]
    fn file_round_trips_and_detects_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        let name = w.path().file_name().unwrap().to_str().unwrap().to_owned();
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        for step in 1..=3 {
            w.write_scalars(step * 100, &[("a/x", step as f64 * 0.5), ("a/y", -1.0)])
                .unwrap();
        }
        w.flush().unwrap();
        let path = w.path().to_owned();
        let evs = read_events(&path).unwrap();
        assert_eq!(evs.len(), 4);
        assert_eq!(evs[0].file_version.as_deref(), Some(FILE_VERSION));
        assert_eq!(evs[3].step, 300);
        assert_eq!(evs[3].scalars[0].value, 1.5);
        assert_eq!(evs[3].scalars[1].tag, "a/y");

        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 6] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(
            read_events(&path),
            Err(TbError::BadCrc { what: "data", .. })
        ));
        std::fs::write(&path, &bytes[..n - 3]).unwrap();
        assert!(matches!(read_events(&path), Err(TbError::Truncated { .. })));
    }

    #[test]
    fn non_finite_scalars_are_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.write_scalars(
            10,
            &[
                ("a/nan", f64::NAN),
                ("a/ok", 0.25),
                ("a/inf", f64::INFINITY),
                ("a/neg_inf", f64::NEG_INFINITY),
                ("a/too_big_for_f32", 1e300),
                ("a/max", f64::from(f32::MAX)),
            ],
        )
        .unwrap();
        // Nothing finite left: no event at all.
        w.write_scalars(20, &[("a/nan", f64::NAN), ("a/inf", f64::INFINITY)])
            .unwrap();
        w.write_event(&Event {
            wall_time: 1.0,
            step: 30,
            file_version: None,
            scalars: vec![
                Scalar {
                    tag: "b/nan".into(),
                    value: f32::NAN,
                },
                Scalar {
                    tag: "b/ok".into(),
                    value: -1.5,
                },
            ],
        })
        .unwrap();
        w.write_scalars(40, &[("a/ok", 0.5)]).unwrap();
        w.flush().unwrap();
        let evs = read_events(w.path()).unwrap();
        let got: Vec<(i64, Vec<(&str, f32)>)> = evs[1..]
            .iter()
            .map(|e| {
                (
                    e.step,
                    e.scalars
                        .iter()
                        .map(|s| (s.tag.as_str(), s.value))
                        .collect(),
                )
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (10, vec![("a/ok", 0.25), ("a/max", f32::MAX)]),
                (30, vec![("b/ok", -1.5)]),
                (40, vec![("a/ok", 0.5)]),
            ]
        );
        assert!(
            evs.iter()
                .flat_map(|e| &e.scalars)
                .all(|s| s.value.is_finite())
        );
    }

    #[test]
    fn second_writer_in_same_second_gets_new_file() {
        let dir = tempfile::tempdir().unwrap();
        let a = EventWriter::create(dir.path()).unwrap();
        let b = EventWriter::create(dir.path()).unwrap();
        assert_ne!(a.path(), b.path());
    }
}
