//! Timely's cluster flags, checked before timely sees them, and what a process of a
//! cluster says when it cannot start or loses a peer.
//!
//! Timely's cluster mode is fail-stop: a process that loses the connection to another
//! cannot go on. Timely's network threads then panic, and every worker after them
//! (`MergeQueue poisoned`), each with a trace. [`timely_config`] checks the flags
//! (the hostfile exists, `-p` is below `-n`) with errors that name the file and the
//! process; [`watch_connections`] installs, once per program, a panic hook that turns
//! the first panic of a timely network thread into one line naming both processes
//! and the peer's address, and ends the process (exit code [`LOST_CONNECTION_EXIT`]);
//! [`ConnectGuard`] ends a process that has not reached every peer in time, where
//! timely would retry for ever.

use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use timely::CommunicationConfig;

use crate::Error;

/// The exit code of a process that lost a peer of its cluster.
pub const LOST_CONNECTION_EXIT: i32 = 3;

/// The exit code of a process that did not reach every peer in time.
pub const CONNECT_TIMEOUT_EXIT: i32 = 4;

/// One process's view of its cluster.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cluster {
    /// This process's index (`-p`).
    pub process: usize,
    /// The addresses of all processes, by index (from the hostfile).
    pub addresses: Vec<String>,
}

impl Cluster {
    /// The number of processes.
    pub fn processes(&self) -> usize {
        self.addresses.len()
    }

    /// `process P of N (ADDRESS)`.
    pub fn describe(&self, process: usize) -> String {
        let address = self.addresses.get(process).map_or("?", String::as_str);
        format!("process {process} of {} ({address})", self.processes())
    }
}

/// Timely's configuration for `args` (`-w`, `-n`, `-p`, `-h`), and the cluster when
/// there is more than one process.
pub fn timely_config(args: &[String]) -> Result<(timely::Config, Option<Cluster>), Error> {
    if args.is_empty() {
        return Ok((timely::Config::thread(), None));
    }
    let shown = args.join(" ");
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    if let Some(hostfile) = flag("-h") {
        if let Err(e) = std::fs::metadata(hostfile) {
            return Err(Error::Cluster {
                message: format!("cannot read the hostfile {hostfile}: {e}"),
            });
        }
    }
    let config =
        timely::Config::from_args(args.iter().cloned()).map_err(|message| Error::Cluster {
            message: format!("cluster flags `{shown}`: {message}"),
        })?;
    let cluster = match &config.communication {
        CommunicationConfig::Cluster {
            process, addresses, ..
        } => {
            if *process >= addresses.len() {
                return Err(Error::Cluster {
                    message: format!(
                        "-p {process} names no process of a cluster of {} (-p counts from 0)",
                        addresses.len()
                    ),
                });
            }
            Some(Cluster {
                process: *process,
                addresses: addresses.clone(),
            })
        }
        _ => None,
    };
    Ok((config, cluster))
}

/// The cluster whose lost connections the panic hook reports.
static WATCHED: OnceLock<Mutex<Option<Cluster>>> = OnceLock::new();

/// Reports the first panic of a timely network thread of `cluster` as one line on
/// standard error and ends the process with [`LOST_CONNECTION_EXIT`]. Other panics go
/// to the hook that was there before. The hook is installed once; a later call only
/// changes the cluster it names.
pub fn watch_connections(cluster: &Cluster) {
    let watched = WATCHED.get_or_init(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let thread = std::thread::current();
            let peer = thread.name().and_then(|name| {
                let index = name
                    .strip_prefix("timely:recv-")
                    .or_else(|| name.strip_prefix("timely:send-"))?;
                index.parse::<usize>().ok()
            });
            let cluster = WATCHED
                .get()
                .and_then(|w| w.lock().ok().and_then(|c| c.clone()));
            match (peer, cluster) {
                (Some(peer), Some(cluster)) => {
                    let cause = panic_message(info.payload());
                    eprintln!(
                        "jointplan: {} lost its connection to {}: {cause}; stopping",
                        cluster.describe(cluster.process),
                        cluster.describe(peer),
                    );
                    std::process::exit(LOST_CONNECTION_EXIT);
                }
                _ => previous(info),
            }
        }));
        Mutex::new(None)
    });
    if let Ok(mut slot) = watched.lock() {
        *slot = Some(cluster.clone());
    }
}

/// The text of a panic's payload.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown cause".to_string()
    }
}

/// Ends the process if it has not reached every peer of its cluster within a time
/// (timely itself retries a refused connection every second, for ever). Dropping the
/// guard, once timely has started, disarms it.
#[derive(Debug)]
pub struct ConnectGuard {
    done: Arc<(Mutex<bool>, std::sync::Condvar)>,
}

impl ConnectGuard {
    /// Arms the guard for `cluster`.
    pub fn arm(cluster: &Cluster, within: Duration) -> Self {
        let done = Arc::new((Mutex::new(false), std::sync::Condvar::new()));
        let watcher = Arc::clone(&done);
        let cluster = cluster.clone();
        std::thread::Builder::new()
            .name("jointplan:connect-timeout".into())
            .spawn(move || {
                let (lock, cvar) = &*watcher;
                let Ok(guard) = lock.lock() else { return };
                let Ok((guard, _)) = cvar.wait_timeout_while(guard, within, |done| !*done) else {
                    return;
                };
                if !*guard {
                    let peers: Vec<String> = (0..cluster.processes())
                        .filter(|&p| p != cluster.process)
                        .map(|p| cluster.describe(p))
                        .collect();
                    eprintln!(
                        "jointplan: {} could not connect to its cluster within {} s \
                         (peers: {}); is every process started, with the same hostfile?",
                        cluster.describe(cluster.process),
                        within.as_secs_f64(),
                        peers.join(", "),
                    );
                    std::process::exit(CONNECT_TIMEOUT_EXIT);
                }
            })
            .ok();
        Self { done }
    }
}

impl Drop for ConnectGuard {
    fn drop(&mut self) {
        let (lock, cvar) = &*self.done;
        if let Ok(mut done) = lock.lock() {
            *done = true;
        }
        cvar.notify_all();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn a_missing_hostfile_is_named() {
        let err = timely_config(&args("-w 1 -n 2 -p 0 -h /nonexistent/hosts")).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("/nonexistent/hosts"), "{text}");
    }

    #[test]
    fn a_process_index_outside_the_cluster_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let hosts = dir.path().join("hosts");
        std::fs::write(&hosts, "127.0.0.1:1\n127.0.0.1:2\n").unwrap();
        let a = args(&format!("-w 1 -n 2 -p 2 -h {}", hosts.display()));
        let text = timely_config(&a).unwrap_err().to_string();
        assert!(
            text.contains("-p 2") && text.contains("cluster of 2"),
            "{text}"
        );
        let a = args(&format!("-w 1 -n 3 -p 0 -h {}", hosts.display()));
        let text = timely_config(&a).unwrap_err().to_string();
        assert!(text.contains("hosts") && text.contains("-n: 3"), "{text}");
    }

    #[test]
    fn an_address_in_use_is_named_in_the_error() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let address = taken.local_addr().unwrap().to_string();
        let dir = tempfile::tempdir().unwrap();
        let hosts = dir.path().join("hosts");
        std::fs::write(&hosts, format!("{address}\n127.0.0.1:1\n")).unwrap();
        let options = crate::run::RunOptions {
            timely_args: args(&format!("-w 1 -n 2 -p 0 -h {}", hosts.display())),
            connect_timeout: Duration::from_secs(30),
            ..Default::default()
        };
        let err = crate::run::run(std::iter::empty(), options).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, Error::Start { .. }) && text.contains(&address),
            "{text}"
        );
    }

    #[test]
    fn a_cluster_names_each_process_by_its_address() {
        let dir = tempfile::tempdir().unwrap();
        let hosts = dir.path().join("hosts");
        std::fs::write(&hosts, "127.0.0.1:7001\n127.0.0.1:7002\n").unwrap();
        let a = args(&format!("-w 2 -n 2 -p 1 -h {}", hosts.display()));
        let (_, cluster) = timely_config(&a).unwrap();
        let cluster = cluster.unwrap();
        assert_eq!(cluster.process, 1);
        assert_eq!(cluster.describe(0), "process 0 of 2 (127.0.0.1:7001)");
        assert_eq!(timely_config(&args("-w 2")).unwrap().1, None);
    }
}
