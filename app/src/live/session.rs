//! Opening a Zenoh session with explicit endpoints: TCP, peer mode, no multicast
//! scouting unless asked for; optionally from a Zenoh configuration file (its access
//! control, for instance).

use anyhow::Context;
use zenoh::{Session, Wait};

/// How a process reaches the Zenoh network.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Endpoints {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints (peers or routers) to connect to.
    pub connect: Vec<String>,
    /// Discover peers by multicast scouting too.
    pub multicast: bool,
    /// A Zenoh configuration file (JSON5) to start from: access control, timeouts and
    /// the like come from it; mode, endpoints and scouting are set over it.
    pub config_file: Option<std::path::PathBuf>,
}

impl Endpoints {
    /// Listen on one endpoint.
    pub fn listen(endpoint: &str) -> Self {
        Self {
            listen: vec![endpoint.to_string()],
            ..Self::default()
        }
    }

    /// Connect to one endpoint.
    pub fn connect(endpoint: &str) -> Self {
        Self {
            connect: vec![endpoint.to_string()],
            ..Self::default()
        }
    }

    /// Opens a session.
    pub fn open(&self) -> anyhow::Result<Session> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| {
                anyhow::anyhow!(
                    "cannot read the Zenoh configuration {}: {e}",
                    path.display()
                )
            })?,
            None => zenoh::Config::default(),
        };
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("zenoh configuration {key} = {value}: {e}"))
        };
        set(&mut config, "mode", "\"peer\"".into())?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            self.multicast.to_string(),
        )?;
        set(
            &mut config,
            "listen/endpoints",
            serde_json::to_string(&self.listen)?,
        )?;
        set(
            &mut config,
            "connect/endpoints",
            serde_json::to_string(&self.connect)?,
        )?;
        // A listener that cannot bind is an error at once, not a retry loop.
        if !self.listen.is_empty() {
            set(&mut config, "listen/exit_on_failure", "true".into())?;
        }
        zenoh::open(config)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| {
                format!(
                    "cannot open a Zenoh session (listen {:?}, connect {:?})",
                    self.listen, self.connect
                )
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zenoh_configuration_file_is_read_and_its_errors_name_it() {
        let dir = tempfile::tempdir().expect("temp dir");
        let missing = dir.path().join("missing.json5");
        let err = Endpoints {
            config_file: Some(missing.clone()),
            ..Endpoints::default()
        }
        .open()
        .expect_err("no such file");
        assert!(format!("{err:#}").contains("missing.json5"), "{err:#}");
        let bad = dir.path().join("bad.json5");
        std::fs::write(&bad, "{ mode: 42 }").expect("writes");
        let err = Endpoints {
            config_file: Some(bad),
            ..Endpoints::default()
        }
        .open()
        .expect_err("a mode must be a string");
        assert!(format!("{err:#}").contains("bad.json5"), "{err:#}");
        // A file with settings of its own (here a lease) opens; jointplan's endpoints
        // are laid over it.
        let good = dir.path().join("good.json5");
        std::fs::write(&good, "{ transport: { link: { tx: { lease: 12000 } } } }").expect("writes");
        let session = Endpoints {
            config_file: Some(good),
            ..Endpoints::default()
        }
        .open()
        .expect("opens");
        let _ = session.close().wait();
    }
}
