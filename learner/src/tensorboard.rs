//! A minimal TensorBoard event-file writer: scalar and histogram summaries in TFRecord framing.
//!
//! TensorBoard reads `events.out.tfevents.*` files: a sequence of records, each
//! `u64 length (LE) | u32 masked crc32c(length) | Event bytes | u32 masked crc32c(bytes)`,
//! where Event is the protobuf `tensorflow.Event`. Only the fields needed for scalars are
//! declared here (field numbers from tensorflow/core/util/event.proto and
//! tensorflow/core/framework/summary.proto).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;

#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(string, optional, tag = "3")]
    file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    summary: Option<Summary>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
    #[prost(message, optional, tag = "4")]
    image: Option<Image>,
    #[prost(message, optional, tag = "5")]
    histo: Option<HistogramProto>,
}

/// An encoded picture (PNG, or an animated GIF, which TensorBoard's images tab plays).
#[derive(Clone, PartialEq, prost::Message)]
struct Image {
    #[prost(int32, tag = "1")]
    height: i32,
    #[prost(int32, tag = "2")]
    width: i32,
    /// 3: RGB.
    #[prost(int32, tag = "3")]
    colorspace: i32,
    #[prost(bytes = "vec", tag = "4")]
    encoded_image_string: Vec<u8>,
}

/// `bucket[i]` counts the values in `(bucket_limit[i-1], bucket_limit[i]]` (the first bucket:
/// up to `bucket_limit[0]`).
#[derive(Clone, PartialEq, prost::Message)]
struct HistogramProto {
    #[prost(double, tag = "1")]
    min: f64,
    #[prost(double, tag = "2")]
    max: f64,
    #[prost(double, tag = "3")]
    num: f64,
    #[prost(double, tag = "4")]
    sum: f64,
    #[prost(double, tag = "5")]
    sum_squares: f64,
    #[prost(double, repeated, tag = "6")]
    bucket_limit: Vec<f64>,
    #[prost(double, repeated, tag = "7")]
    bucket: Vec<f64>,
}

/// Most buckets a histogram of whole numbers gets (wider ones beyond).
const MAX_BUCKETS: u64 = 64;

impl HistogramProto {
    /// Whole numbers (stalenesses): one bucket per value up to 64 distinct values, then
    /// equally wide ones.
    fn of_counts(values: &[u64]) -> HistogramProto {
        let max = values.iter().copied().max().unwrap_or(0);
        let width = (max + 1).div_ceil(MAX_BUCKETS).max(1);
        let buckets = (max / width + 1) as usize;
        let mut bucket = vec![0.0; buckets];
        for &v in values {
            // Value v lies in (limit[i-1], limit[i]] with limit[i] = (i + 1) * width - 1.
            bucket[(v / width) as usize] += 1.0;
        }
        let as_f64 = || values.iter().map(|&v| v as f64);
        HistogramProto {
            min: values.iter().copied().min().unwrap_or(0) as f64,
            max: max as f64,
            num: values.len() as f64,
            sum: as_f64().sum(),
            sum_squares: as_f64().map(|v| v * v).sum(),
            bucket_limit: (0..buckets as u64)
                .map(|i| ((i + 1) * width - 1) as f64)
                .collect(),
            bucket,
        }
    }
}

/// Appends scalar summaries to one event file.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<seconds>.rally` and writes the file-version record.
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let seconds = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let path = dir.join(format!("events.out.tfevents.{seconds}.rally"));
        let out = BufWriter::new(File::create(&path)?);
        let mut writer = EventWriter { path, out };
        writer.write_event(&Event {
            wall_time: wall_time(),
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        writer.out.flush()?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one event holding `scalars` at `step`, and flushes so TensorBoard sees it live.
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f64)]) -> std::io::Result<()> {
        let value = scalars
            .iter()
            .map(|(tag, v)| SummaryValue {
                tag: (*tag).to_string(),
                simple_value: Some(*v as f32),
                image: None,
                histo: None,
            })
            .collect();
        self.summary(step, value)
    }

    /// Writes one histogram of whole numbers at `step` (nothing when `values` is empty).
    pub fn histogram(&mut self, step: u64, tag: &str, values: &[u64]) -> std::io::Result<()> {
        if values.is_empty() {
            return Ok(());
        }
        let value = vec![SummaryValue {
            tag: tag.to_string(),
            simple_value: None,
            image: None,
            histo: Some(HistogramProto::of_counts(values)),
        }];
        self.summary(step, value)
    }

    /// Writes one picture at `step`: `encoded` PNG or GIF bytes of a `width` x `height` RGB
    /// image (TensorBoard's images tab; a GIF plays there).
    pub fn image(
        &mut self,
        step: u64,
        tag: &str,
        (width, height): (u32, u32),
        encoded: Vec<u8>,
    ) -> std::io::Result<()> {
        let value = vec![SummaryValue {
            tag: tag.to_string(),
            simple_value: None,
            image: Some(Image {
                height: i32::try_from(height).unwrap_or(i32::MAX),
                width: i32::try_from(width).unwrap_or(i32::MAX),
                colorspace: 3,
                encoded_image_string: encoded,
            }),
            histo: None,
        }];
        self.summary(step, value)
    }

    fn summary(&mut self, step: u64, value: Vec<SummaryValue>) -> std::io::Result<()> {
        self.write_event(&Event {
            wall_time: wall_time(),
            step: i64::try_from(step).unwrap_or(i64::MAX),
            file_version: None,
            summary: Some(Summary { value }),
        })?;
        self.out.flush()
    }

    fn write_event(&mut self, event: &Event) -> std::io::Result<()> {
        let data = event.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(&data)?;
        self.out.write_all(&masked_crc(&data).to_le_bytes())
    }
}

fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// TFRecord's CRC: crc32c, rotated right by 15 bits, plus a constant.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The events of a file, checking each record's framing and checksums.
    fn read_events(path: &Path) -> Vec<Event> {
        let bytes = std::fs::read(path).unwrap();
        let mut events = Vec::new();
        let mut rest = bytes.as_slice();
        while !rest.is_empty() {
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            let len_crc = u32::from_le_bytes(rest[8..12].try_into().unwrap());
            assert_eq!(len_crc, masked_crc(&rest[..8]));
            let data = &rest[12..12 + len];
            let data_crc = u32::from_le_bytes(rest[12 + len..16 + len].try_into().unwrap());
            assert_eq!(data_crc, masked_crc(data));
            events.push(Event::decode(data).unwrap());
            rest = &rest[16 + len..];
        }
        events
    }

    #[test]
    fn an_image_carries_its_size_colour_space_and_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        let gif = b"GIF89a...".to_vec();
        writer
            .image(12, "eval/desert/video", (84, 42), gif.clone())
            .unwrap();
        let events = read_events(writer.path());
        let value = &events[1].summary.as_ref().unwrap().value[0];
        assert_eq!(
            (events[1].step, value.tag.as_str()),
            (12, "eval/desert/video")
        );
        let image = value.image.as_ref().unwrap();
        assert_eq!((image.width, image.height, image.colorspace), (84, 42, 3));
        assert_eq!(image.encoded_image_string, gif);
        assert_eq!(value.simple_value, None);
    }

    #[test]
    fn records_are_framed_and_checksummed() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        writer.scalars(42, &[("train/speed_kmh", 31.5)]).unwrap();
        let events = read_events(writer.path());
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        let value = &events[1].summary.as_ref().unwrap().value[0];
        assert_eq!(events[1].step, 42);
        assert_eq!(value.tag, "train/speed_kmh");
        assert_eq!(value.simple_value, Some(31.5));
    }

    #[test]
    fn histograms_count_each_whole_number_in_its_bucket() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        writer.histogram(7, "learner/staleness", &[]).unwrap();
        writer
            .histogram(7, "learner/staleness", &[0, 2, 2, 3])
            .unwrap();
        let events = read_events(writer.path());
        assert_eq!(events.len(), 2, "an empty histogram writes nothing");
        let value = &events[1].summary.as_ref().unwrap().value[0];
        let h = value.histo.as_ref().unwrap();
        assert_eq!(h.bucket_limit, [0.0, 1.0, 2.0, 3.0]);
        assert_eq!(h.bucket, [1.0, 0.0, 2.0, 1.0]);
        assert_eq!(
            (h.min, h.max, h.num, h.sum, h.sum_squares),
            (0.0, 3.0, 4.0, 7.0, 17.0)
        );

        // Beyond 64 values, buckets widen and every value still lands in one.
        let wide = HistogramProto::of_counts(&[0, 100, 200]);
        assert!(wide.bucket.len() <= 64);
        assert_eq!(wide.bucket.iter().sum::<f64>(), 3.0);
        let last = *wide.bucket_limit.last().unwrap();
        assert!(last >= 200.0 && wide.bucket_limit[wide.bucket_limit.len() - 2] < 200.0);
    }
}
