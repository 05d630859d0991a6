//! `--topic-pattern`: which part of a ROS 2 topic names the robot.

use std::path::Path;

use anyhow::Context;
use clap::Args;
use jointplan_io::ros2::TopicPatterns;

/// The topic patterns of commands that read MCAP files.
#[derive(Debug, Clone, Default, Args)]
pub struct TopicArgs {
    /// ROS 2 bags: the part of a topic that names the robot, e.g. `/{robot}/cmd_vel`.
    /// `{robot}` matches one or more characters other than `/`, `*` any characters other
    /// than `/`, `**` anything. Repeat the flag for several patterns; the first that
    /// matches wins. Default `/{robot}/**`: the first path segment. Can also be given as
    /// `topic_patterns = [...]` in the `--config` file.
    #[arg(long = "topic-pattern", value_name = "PATTERN")]
    pub topic_patterns: Vec<String>,
}

/// The one key this module reads from a `--config` file; the pipeline ignores it.
#[derive(Debug, Default, serde::Deserialize)]
struct FileKeys {
    #[serde(default)]
    topic_patterns: Vec<String>,
}

impl TopicArgs {
    /// The patterns: the flags if any, else `topic_patterns` of the config file if it has
    /// the key, else the default.
    pub fn patterns(&self, config: Option<&Path>) -> anyhow::Result<TopicPatterns> {
        let mut patterns = self.topic_patterns.clone();
        if patterns.is_empty() {
            if let Some(path) = config {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                let keys: FileKeys = if path.extension().is_some_and(|e| e == "json") {
                    serde_json::from_str(&text)?
                } else {
                    toml::from_str(&text)?
                };
                patterns = keys.topic_patterns;
            }
        }
        Ok(TopicPatterns::parse(&patterns)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_then_the_config_file_then_the_default() {
        let dir = tempfile::tempdir().expect("tempdir");
        let toml = dir.path().join("p.toml");
        std::fs::write(
            &toml,
            "topic_patterns = [\"/fleet/{robot}/*\"]\n[segment]\nn_t = 50\n",
        )
        .expect("writes");
        let json = dir.path().join("p.json");
        std::fs::write(&json, r#"{"allowed_lateness_ms": 5}"#).expect("writes");
        let none = TopicArgs::default();
        let p = none.patterns(Some(&toml)).expect("parses");
        assert_eq!(p.robot("/fleet/r7/odom"), Some("r7"));
        assert_eq!(p.robot("/r7/odom"), None);
        assert_eq!(
            none.patterns(Some(&json)).expect("parses"),
            TopicPatterns::default()
        );
        assert_eq!(
            none.patterns(None).expect("parses"),
            TopicPatterns::default()
        );
        let flag = TopicArgs {
            topic_patterns: vec!["/{robot}_odom".into()],
        };
        let p = flag.patterns(Some(&toml)).expect("parses");
        assert_eq!(p.robot("/r7_odom"), Some("r7"));
        assert_eq!(p.robot("/fleet/r7/odom"), None);
        let bad = TopicArgs {
            topic_patterns: vec!["/cmd_vel".into()],
        };
        let err = bad.patterns(None).expect_err("no {robot}");
        assert!(err.to_string().contains("{robot}"), "{err}");
    }
}
