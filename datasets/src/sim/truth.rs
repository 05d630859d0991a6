//! Ground truth of a simulated run: what each robot was doing at each tick, and
//! which robots were doing it together; with a small CSV format for evaluation.
//!
//! The file has the header `robot,t_ns,action,group` and one row per observation:
//!
//! ```text
//! robot,t_ns,action,group
//! r1,1262304000000000000,Search,r1-0
//! r2,1262304000000000000,Search,r2-0
//! ```
//!
//! A *group* is one contiguous segment of one action. Robots pushing the same box
//! together share the group `push-<box id>`; any other segment is its robot's own,
//! `<robot>-<n>`, where `n` counts that robot's segments from 0 (joint segments
//! included, so the numbers say where a segment falls in the robot's sequence).
//! Fields that hold a comma or a double quote are quoted, with `""` for a quote.

use super::engine::{Frame, Phase};
use super::SimError;
use jointplan_schemas::Hypothesis;
use std::io::{self, BufRead, Write};

/// The header line of a truth CSV file.
pub const TRUTH_CSV_HEADER: &str = "robot,t_ns,action,group";

/// What one robot was doing at one tick: the ground truth of one observation.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct TruthRow {
    /// Robot id.
    pub robot: String,
    /// Time stamp of the observation, ns since the Unix epoch.
    pub t_ns: i64,
    /// The teleoperator's behaviour state at that tick.
    pub action: Hypothesis,
    /// The group segment: `push-boxN` while pushing box N jointly, else `<robot>-<n>`.
    pub group: String,
}

/// The ground-truth rows of a run, in the same order as its observations.
pub(crate) fn truth_rows(
    ids: &[String],
    frames: &[Frame],
    times_ns: &[i64],
    order: &[usize],
) -> Vec<TruthRow> {
    // Per robot and tick: the group id, counting segments as they change.
    let mut groups: Vec<Vec<String>> = vec![Vec::with_capacity(frames.len()); ids.len()];
    for (i, id) in ids.iter().enumerate() {
        let mut seg = 0usize;
        let mut prev: Option<(Hypothesis, Option<usize>)> = None;
        for f in frames {
            let Some(r) = f.robots.get(i) else { continue };
            let key = (r.phase.action(), r.joint);
            if prev.is_some_and(|p| p != key) {
                seg += 1;
            }
            prev = Some(key);
            groups[i].push(match r.joint {
                Some(m) if r.phase == Phase::Push => format!("push-box{}", m + 1),
                _ => format!("{id}-{seg}"),
            });
        }
    }
    let mut rows = Vec::with_capacity(frames.len() * order.len());
    for (k, (f, &t_ns)) in frames.iter().zip(times_ns).enumerate() {
        for &i in order {
            let (Some(r), Some(id), Some(g)) = (f.robots.get(i), ids.get(i), groups[i].get(k))
            else {
                continue;
            };
            rows.push(TruthRow {
                robot: id.clone(),
                t_ns,
                action: r.phase.action(),
                group: g.clone(),
            });
        }
    }
    rows
}

fn write_field(w: &mut impl Write, s: &str) -> io::Result<()> {
    if s.contains(['\n', '\r']) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("truth CSV field holds a line break: {s:?}"),
        ));
    }
    if s.contains([',', '"']) {
        write!(w, "\"{}\"", s.replace('"', "\"\""))
    } else {
        w.write_all(s.as_bytes())
    }
}

/// Writes rows as truth CSV (header [`TRUTH_CSV_HEADER`], one line per row).
///
/// Fails with `InvalidInput` if a robot or group id holds a line break.
pub fn write_truth_csv(mut w: impl Write, rows: &[TruthRow]) -> io::Result<()> {
    writeln!(w, "{TRUTH_CSV_HEADER}")?;
    for r in rows {
        write_field(&mut w, &r.robot)?;
        write!(w, ",{},{},", r.t_ns, r.action)?;
        write_field(&mut w, &r.group)?;
        writeln!(w)?;
    }
    w.flush()
}

/// Splits one CSV line into fields, honouring double quotes.
fn split_fields(line: &str) -> Option<Vec<String>> {
    let mut fields = Vec::new();
    let mut cur = String::new();
    let mut chars = line.chars().peekable();
    let mut quoted = false;
    let mut at_start = true;
    while let Some(c) = chars.next() {
        if quoted {
            if c == '"' {
                if chars.peek() == Some(&'"') {
                    chars.next();
                    cur.push('"');
                } else {
                    quoted = false;
                }
            } else {
                cur.push(c);
            }
        } else if c == '"' && at_start {
            quoted = true;
            at_start = false;
        } else if c == ',' {
            fields.push(std::mem::take(&mut cur));
            at_start = true;
        } else {
            cur.push(c);
            at_start = false;
        }
    }
    if quoted {
        return None;
    }
    fields.push(cur);
    Some(fields)
}

/// Reads truth CSV as written by [`write_truth_csv`]. Blank lines are skipped.
pub fn read_truth_csv(r: impl BufRead) -> Result<Vec<TruthRow>, SimError> {
    let mut lines = r.lines();
    let header = lines.next().transpose()?.unwrap_or_default();
    let header = header.trim_end_matches('\r');
    if header.trim_start_matches('\u{feff}') != TRUTH_CSV_HEADER {
        return Err(SimError::CsvHeader {
            found: header.to_string(),
        });
    }
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate() {
        let line_no = k + 2;
        let line = line?;
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let fields = split_fields(line).ok_or(SimError::CsvRow {
            line: line_no,
            reason: "unterminated quote",
        })?;
        let [robot, t_ns, action, group]: [String; 4] =
            fields
                .try_into()
                .map_err(|f: Vec<String>| SimError::CsvRow {
                    line: line_no,
                    reason: if f.len() < 4 {
                        "fewer than 4 fields"
                    } else {
                        "more than 4 fields"
                    },
                })?;
        let t_ns = t_ns.trim().parse::<i64>().map_err(|_| SimError::CsvField {
            line: line_no,
            field: "t_ns",
            value: t_ns.clone(),
        })?;
        let action = action
            .trim()
            .parse::<Hypothesis>()
            .map_err(|_| SimError::CsvField {
                line: line_no,
                field: "action",
                value: action.clone(),
            })?;
        rows.push(TruthRow {
            robot,
            t_ns,
            action,
            group,
        });
    }
    Ok(rows)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    fn row(robot: &str, t_ns: i64, action: Hypothesis, group: &str) -> TruthRow {
        TruthRow {
            robot: robot.into(),
            t_ns,
            action,
            group: group.into(),
        }
    }

    #[test]
    fn round_trip_with_quoting() {
        let rows = vec![
            row("r1", 1, Hypothesis::Search, "r1-0"),
            row("odd,id", -5, Hypothesis::Push, "push \"box\",1"),
            row("", i64::MAX, Hypothesis::Idle, ""),
        ];
        let mut buf = Vec::new();
        write_truth_csv(&mut buf, &rows).unwrap();
        let text = String::from_utf8(buf.clone()).unwrap();
        assert!(text.starts_with("robot,t_ns,action,group\nr1,1,Search,r1-0\n"));
        assert_eq!(read_truth_csv(&buf[..]).unwrap(), rows);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(matches!(
            read_truth_csv(&b"robot,t,action,group\n"[..]),
            Err(SimError::CsvHeader { .. })
        ));
        assert!(matches!(
            read_truth_csv(&b""[..]),
            Err(SimError::CsvHeader { .. })
        ));
        assert!(matches!(
            read_truth_csv(&b"robot,t_ns,action,group\nr1,x,Idle,g\n"[..]),
            Err(SimError::CsvField {
                line: 2,
                field: "t_ns",
                ..
            })
        ));
        assert!(matches!(
            read_truth_csv(&b"robot,t_ns,action,group\nr1,1,Fly,g\n"[..]),
            Err(SimError::CsvField {
                field: "action",
                ..
            })
        ));
        assert!(matches!(
            read_truth_csv(&b"robot,t_ns,action,group\n\nr1,1,Idle\n"[..]),
            Err(SimError::CsvRow { line: 3, .. })
        ));
        assert!(matches!(
            read_truth_csv(&b"robot,t_ns,action,group\nr1,1,Idle,\"g\n"[..]),
            Err(SimError::CsvRow { .. })
        ));
        let crlf = b"robot,t_ns,action,group\r\nr1,1,Dock,r1-4\r\n";
        assert_eq!(
            read_truth_csv(&crlf[..]).unwrap(),
            vec![row("r1", 1, Hypothesis::Dock, "r1-4")]
        );
        let mut sink = Vec::new();
        assert!(write_truth_csv(&mut sink, &[row("a\nb", 0, Hypothesis::Idle, "g")]).is_err());
    }
}
