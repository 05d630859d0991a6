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
