//! The viewer flags that `serve` and a paced `replay` share: the plan page, the
//! Foxglove server, the token, the per-client bound.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_app::viewers::{ViewerOptions, Viewers};
use jointplan_schemas::TaskMap;

/// Where viewers connect.
#[derive(Debug, Clone, ClapArgs)]
pub struct ViewerArgs {
    /// Serve the live plan page (`/`, `/plan.json`, `/events`) on this address, e.g.
    /// `127.0.0.1:8080`.
    #[arg(long, value_name = "ADDR")]
    pub http: Option<SocketAddr>,
    /// Serve Foxglove's WebSocket protocol on this address, e.g. `127.0.0.1:8765`
    /// (open `ws://127.0.0.1:8765` in Foxglove).
    #[arg(long, value_name = "ADDR")]
    pub foxglove: Option<SocketAddr>,
    /// Viewers must give this token (`?token=` or `Authorization: Bearer`); required to
    /// bind an address other than loopback.
    #[arg(long, value_name = "TOKEN", conflicts_with = "token_file")]
    pub token: Option<String>,
    /// Read the token from this file (its first line).
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// Bytes each viewer may fall behind before it is dropped (suffix K or M allowed).
    #[arg(long, value_name = "BYTES", default_value = "4M", value_parser = parse_bytes)]
    pub viewer_queue: usize,
}

fn parse_bytes(s: &str) -> Result<usize, String> {
    let s = s.trim();
    let (digits, scale) = match s.as_bytes().last() {
        Some(b'K' | b'k') => (&s[..s.len() - 1], 1usize << 10),
        Some(b'M' | b'm') => (&s[..s.len() - 1], 1 << 20),
        Some(b'G' | b'g') => (&s[..s.len() - 1], 1 << 30),
        _ => (s, 1),
    };
    let n: usize = digits
        .parse()
        .map_err(|_| format!("`{s}` is not a size in bytes (e.g. 4M, 512K, 100000)"))?;
    n.checked_mul(scale)
        .ok_or_else(|| format!("`{s}` is too large"))
}

impl ViewerArgs {
    /// The options these flags give.
    pub fn options(&self) -> anyhow::Result<ViewerOptions> {
        let token = match (&self.token, &self.token_file) {
            (Some(t), _) => Some(t.clone()),
            (None, Some(path)) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read the token file {}", path.display()))?;
                let t = text.lines().next().unwrap_or("").trim().to_string();
                anyhow::ensure!(!t.is_empty(), "the token file {} is empty", path.display());
                Some(t)
            }
            (None, None) => None,
        };
        if let Some(t) = &token {
            anyhow::ensure!(
                t.len() >= 8 && t.chars().all(|c| c.is_ascii_graphic()),
                "a token is at least 8 printable characters, without spaces"
            );
        }
        Ok(ViewerOptions {
            http: self.http,
            foxglove: self.foxglove,
            token,
            queue_bytes: self.viewer_queue,
        })
    }

    /// Starts the viewers asked for (none: `None`) and prints where they are.
    pub fn start(
        &self,
        task: Option<TaskMap>,
        quiet: bool,
    ) -> anyhow::Result<Option<Arc<Viewers>>> {
        jointplan_app::replay::start_viewers(&self.options()?, task, quiet)
    }
}

#[cfg(test)]
mod tests {
    use super::parse_bytes;

    #[test]
    fn sizes_take_a_suffix() {
        assert_eq!(parse_bytes("4M"), Ok(4 << 20));
        assert_eq!(parse_bytes("512k"), Ok(512 << 10));
        assert_eq!(parse_bytes("100000"), Ok(100_000));
        assert!(parse_bytes("lots").is_err());
        assert!(parse_bytes("99999999999999999999G").is_err());
    }
}
