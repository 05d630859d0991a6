//! Describes any MCAP file: profile, channels, counts, time range, chunks, metadata.
//!
//! [`inspect`] works on files from any writer (jointplan's own, ROS 2 bags with CDR
//! messages, ...). It reads the summary section when the file has a sound one (start magic,
//! footer, end magic, summary CRC, statistics), which costs a few seeks; otherwise it scans
//! the whole file with bounded memory, decompressing and CRC-checking every chunk. A file
//! that is truncated or damaged is an error that names the file and byte offset.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use mcap::records::{op, Record};
use mcap::MAGIC;

use crate::mcap::{ChannelDef, ChannelKind, McapFile, Scan};
use crate::ros2::{MessageType, TopicPatterns};
use crate::{Error, Result};

/// One channel of an inspected file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelSummary {
    /// Channel id.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding, e.g. `json` or `cdr`.
    pub message_encoding: String,
    /// Schema name (empty without a schema).
    pub schema_name: String,
    /// Schema encoding, e.g. `jsonschema`, `ros2msg`, `ros2idl` (empty without a schema).
    pub schema_encoding: String,
    /// Messages on the channel.
    pub messages: u64,
}

/// What [`inspect`] found in a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InspectReport {
    /// The file.
    pub path: PathBuf,
    /// Its length in bytes.
    pub file_len: u64,
    /// Header profile, e.g. `ros2` or `jointplan` (may be empty).
    pub profile: String,
    /// Header library, the writer's name.
    pub library: String,
    /// Whether the figures come from the summary section (`false`: from a full scan).
    pub from_summary: bool,
    /// Channels, by id.
    pub channels: Vec<ChannelSummary>,
    /// Messages in the file.
    pub messages: u64,
    /// Earliest message log time, ns.
    pub start_ns: Option<u64>,
    /// Latest message log time, ns.
    pub end_ns: Option<u64>,
    /// Chunk records.
    pub chunks: u64,
    /// Chunks per compression (`""` = uncompressed).
    pub compression: BTreeMap<String, u64>,
    /// Names of the metadata records, in file order.
    pub metadata: Vec<String>,
    /// Attachment records.
    pub attachments: u64,
}

/// Inspects an MCAP file. See the [module docs](self).
pub fn inspect(path: impl AsRef<Path>) -> Result<InspectReport> {
    let mut file = McapFile::open(path.as_ref())?;
    if let Some(summary) = file.trusted_summary() {
        if let Some(stats) = &summary.stats {
            let header = read_header(&mut file)?;
            let mut channels: Vec<ChannelSummary> = summary
                .channels
                .values()
                .map(|c| ChannelSummary {
                    id: c.id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    schema_name: c
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    schema_encoding: c
                        .schema
                        .as_ref()
                        .map(|s| s.encoding.clone())
                        .unwrap_or_default(),
                    messages: stats
                        .channel_message_counts
                        .get(&c.id)
                        .copied()
                        .unwrap_or(0),
                })
                .collect();
            channels.sort_by_key(|c| c.id);
            let mut compression = BTreeMap::new();
            for c in &summary.chunk_indexes {
                *compression.entry(c.compression.clone()).or_default() += 1;
            }
            let has_messages = stats.message_count > 0;
            // Some writers (mcap Go) treat a log time of 0 as "unset" in the statistics, so
            // the chunk indexes are consulted too; chunks without messages (0, 0) are not.
            let (start_ns, end_ns) = summary
                .chunk_indexes
                .iter()
                .filter(|c| c.message_end_time > 0)
                .fold(
                    (stats.message_start_time, stats.message_end_time),
                    |(s, e), c| (s.min(c.message_start_time), e.max(c.message_end_time)),
                );
            return Ok(InspectReport {
                path: file.path.clone(),
                file_len: file.len,
                profile: header.0,
                library: header.1,
                from_summary: true,
                channels,
                messages: stats.message_count,
                start_ns: has_messages.then_some(start_ns),
                end_ns: has_messages.then_some(end_ns),
                chunks: u64::from(stats.chunk_count).max(summary.chunk_indexes.len() as u64),
                compression,
                metadata: summary
                    .metadata_indexes
                    .iter()
                    .map(|m| m.name.clone())
                    .collect(),
                attachments: u64::from(stats.attachment_count)
                    .max(summary.attachment_indexes.len() as u64),
            });
        }
    }
    let scan = file.scan();
    from_scan(&file, scan)
}

fn from_scan(file: &McapFile, scan: Scan) -> Result<InspectReport> {
    if let Some(fault) = scan.fault {
        return Err(fault);
    }
    let channels = scan
        .channels
        .values()
        .map(|c| ChannelSummary {
            id: c.id,
            topic: c.topic.clone(),
            message_encoding: c.message_encoding.clone(),
            schema_name: c.schema_name.clone().unwrap_or_default(),
            schema_encoding: c.schema_encoding.clone().unwrap_or_default(),
            messages: scan.channel_messages.get(&c.id).copied().unwrap_or(0),
        })
        .collect();
    let (profile, library) = scan
        .header
        .map(|h| (h.profile, h.library))
        .unwrap_or_default();
    Ok(InspectReport {
        path: file.path.clone(),
        file_len: file.len,
        profile,
        library,
        from_summary: false,
        channels,
        messages: scan.messages,
        start_ns: scan.time_range.map(|r| r.0),
        end_ns: scan.time_range.map(|r| r.1),
        chunks: scan.chunks,
        compression: scan.compression,
        metadata: scan.metadata.into_iter().map(|m| m.name).collect(),
        attachments: scan.attachments,
    })
}

/// Reads the header record, which follows the start magic: (profile, library).
fn read_header(file: &mut McapFile) -> Result<(String, String)> {
    let at = MAGIC.len() as u64;
    let mut buf = Vec::new();
    file.read_at(at, 9, &mut buf)?;
    let len = buf
        .get(1..9)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(u64::from_le_bytes)
        .unwrap_or(u64::MAX);
    if buf.first() != Some(&op::HEADER) {
        return Err(Error::Corrupt {
            path: file.path.clone(),
            offset: at,
            source: mcap::McapError::BadIndex,
        });
    }
    file.read_record_at(at, len.saturating_add(9), op::HEADER, &mut buf)?;
    match mcap::parse_record(op::HEADER, buf.get(9..).unwrap_or_default()) {
        Ok(Record::Header(h)) => Ok((h.profile, h.library)),
        Ok(_) => Ok(Default::default()),
        Err(source) => Err(Error::Corrupt {
            path: file.path.clone(),
            offset: at,
            source,
        }),
    }
}

impl InspectReport {
    /// How the observation reader takes each channel, by id: `Ok` with what it reads
    /// (the robot, and the ROS 2 type), or `Err` with why it skips the channel.
    pub fn readings(
        &self,
        patterns: &TopicPatterns,
    ) -> Vec<(ChannelSummary, std::result::Result<String, String>)> {
        let non_empty = |s: &str| (!s.is_empty()).then(|| s.to_string());
        self.channels
            .iter()
            .map(|c| {
                let def = ChannelDef {
                    id: c.id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    schema_name: non_empty(&c.schema_name),
                    schema_encoding: non_empty(&c.schema_encoding),
                };
                let reading = def.classify(patterns).map(|kind| match kind {
                    ChannelKind::Observations { robot } => {
                        format!("observations of robot `{robot}`")
                    }
                    ChannelKind::Ros2 { robot, ty } => {
                        let what = match ty {
                            MessageType::Twist => "commands",
                            MessageType::Odometry | MessageType::PoseStamped => "poses",
                        };
                        format!("{what} of robot `{robot}` ({ty}, CDR)")
                    }
                });
                (c.clone(), reading)
            })
            .collect()
    }
}

fn compression_name(c: &str) -> &str {
    if c.is_empty() {
        "none"
    } else {
        c
    }
}

impl fmt::Display for InspectReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let or_dash = |s: &str| {
            if s.is_empty() {
                "-".to_string()
            } else {
                s.to_string()
            }
        };
        writeln!(
            f,
            "file:        {} ({} bytes)",
            self.path.display(),
            self.file_len
        )?;
        writeln!(f, "profile:     {}", or_dash(&self.profile))?;
        writeln!(f, "library:     {}", or_dash(&self.library))?;
        writeln!(
            f,
            "read from:   {}",
            if self.from_summary {
                "summary section"
            } else {
                "full scan (no usable summary)"
            }
        )?;
        writeln!(f, "messages:    {}", self.messages)?;
        match (self.start_ns, self.end_ns) {
            (Some(s), Some(e)) => writeln!(
                f,
                "time range:  {s} .. {e} ns ({:.3} s)",
                e.saturating_sub(s) as f64 * 1e-9
            )?,
            _ => writeln!(f, "time range:  -")?,
        }
        let compression: Vec<String> = self
            .compression
            .iter()
            .map(|(c, n)| format!("{}: {n}", compression_name(c)))
            .collect();
        if compression.is_empty() {
            writeln!(f, "chunks:      {}", self.chunks)?;
        } else {
            writeln!(
                f,
                "chunks:      {} ({})",
                self.chunks,
                compression.join(", ")
            )?;
        }
        writeln!(
            f,
            "metadata:    {}",
            if self.metadata.is_empty() {
                "-".to_string()
            } else {
                self.metadata.join(", ")
            }
        )?;
        writeln!(f, "attachments: {}", self.attachments)?;
        writeln!(f, "channels:    {}", self.channels.len())?;
        let header = [
            "id",
            "topic",
            "messages",
            "encoding",
            "schema",
            "schema encoding",
        ];
        let rows: Vec<[String; 6]> = self
            .channels
            .iter()
            .map(|c| {
                [
                    c.id.to_string(),
                    c.topic.clone(),
                    c.messages.to_string(),
                    or_dash(&c.message_encoding),
                    or_dash(&c.schema_name),
                    or_dash(&c.schema_encoding),
                ]
            })
            .collect();
        let mut widths = header.map(str::len);
        for row in &rows {
            for (w, cell) in widths.iter_mut().zip(row) {
                *w = (*w).max(cell.chars().count());
            }
        }
        let line = |f: &mut fmt::Formatter<'_>, cells: [&str; 6]| -> fmt::Result {
            write!(f, " ")?;
            for (i, (cell, w)) in cells.iter().zip(widths).enumerate() {
                // Numbers right-aligned, text left-aligned.
                if i == 0 || i == 2 {
                    write!(f, " {cell:>w$}")?;
                } else {
                    write!(f, " {cell:<w$}")?;
                }
            }
            writeln!(f)
        };
        line(f, header)?;
        for row in &rows {
            line(f, row.each_ref().map(String::as_str))?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use crate::mcap::{McapObservationWriter, McapWriteOptions};
    use crate::test_support::{demo, mcap_files, shared_dataset, task};

    /// The report a full scan gives, even when the file has a summary.
    fn by_scan(path: &Path) -> Result<InspectReport> {
        let mut file = McapFile::open(path)?;
        let scan = file.scan();
        from_scan(&file, scan)
    }

    fn same_figures(a: &InspectReport, b: &InspectReport) {
        assert_eq!(a.profile, b.profile);
        assert_eq!(a.library, b.library);
        assert_eq!(a.channels, b.channels, "{}", a.path.display());
        assert_eq!(a.messages, b.messages);
        assert_eq!((a.start_ns, a.end_ns), (b.start_ns, b.end_ns));
        assert_eq!(a.chunks, b.chunks);
        assert_eq!(a.compression, b.compression);
        assert_eq!(a.metadata, b.metadata);
        assert_eq!(a.attachments, b.attachments);
    }

    #[test]
    fn our_files_inspect_alike_with_and_without_summary() {
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(3, 40);
        let mut reports = Vec::new();
        for summary in [true, false] {
            let path = dir.path().join(format!("demo-{summary}.mcap"));
            let options = McapWriteOptions {
                chunk_size_bytes: 16 * 1024,
                summary,
                ..McapWriteOptions::default()
            };
            let mut w =
                McapObservationWriter::create_with_options(&path, Some(&task()), &options).unwrap();
            for o in &rows {
                w.write(o).unwrap();
            }
            w.finish().unwrap();
            let report = inspect(&path).unwrap();
            assert_eq!(report.from_summary, summary);
            reports.push(report);
        }
        let r = &reports[0];
        same_figures(r, &reports[1]);
        assert_eq!(r.profile, "jointplan");
        assert_eq!(r.messages, 120);
        assert_eq!(r.metadata, vec!["jointplan.task".to_string()]);
        assert_eq!(r.channels.len(), 3);
        assert!(r.channels.iter().all(|c| c.messages == 40
            && c.message_encoding == "json"
            && c.schema_name == "jointplan.Observation"
            && c.schema_encoding == "jsonschema"));
        assert_eq!(r.start_ns, Some(rows[0].t_ns as u64));
        assert_eq!(r.end_ns, Some(rows[rows.len() - 1].t_ns as u64));
        assert!(r.chunks > 3 && r.compression.keys().eq(["zstd"]));
        let table = r.to_string();
        assert!(
            table.contains("/robots/r2/observation") && table.contains("jsonschema"),
            "{table}"
        );

        let bytes = std::fs::read(&r.path).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = inspect(&cut).unwrap_err();
        assert!(matches!(err, Error::Truncated { .. }), "{err}");
        assert!(
            err.to_string().contains("cut.mcap") && err.offset().is_some(),
            "{err}"
        );
    }

    #[test]
    fn every_real_ros2_bag_inspects_and_shows_the_wrong_encoding() {
        let Some(dir) = shared_dataset("mcap/ros2-rosbag2") else {
            return;
        };
        let files = mcap_files(&dir);
        assert!(
            files.len() >= 10,
            "only {} bags under {}",
            files.len(),
            dir.display()
        );
        let mut wrong = Vec::new();
        for path in &files {
            let report = inspect(path).unwrap_or_else(|e| panic!("{e}"));
            let table = report.to_string();
            println!("{table}");
            assert!(
                report.messages > 0 || !report.channels.is_empty(),
                "{table}"
            );
            let channel_total: u64 = report.channels.iter().map(|c| c.messages).sum();
            assert_eq!(channel_total, report.messages, "{table}");
            same_figures(&report, &by_scan(path).unwrap());
            // The observation reader skips every ROS 2 channel, and says so.
            let mut reader =
                crate::McapObservationReader::open(path, &crate::ReadOptions::all()).unwrap();
            assert!(
                reader.by_ref().all(|item| item.is_err()),
                "{}",
                path.display()
            );
            let skipped = reader.skipped_channels();
            assert_eq!(skipped.len(), report.channels.len());
            assert_eq!(
                skipped.iter().map(|s| s.messages).sum::<u64>(),
                report.messages
            );
            if table.contains("wrong_format") {
                wrong.push(path.clone());
            }
        }
        assert!(
            wrong
                .iter()
                .any(|p| p.to_string_lossy().contains("wrong_rmw")),
            "no bag shows `wrong_format`: {wrong:?}"
        );
    }
}
