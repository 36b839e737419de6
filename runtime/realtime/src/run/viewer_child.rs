//! The live view of a run (`--view ADDR`): `invs-runtime view` started as a child process
//! before the nodes, an outside client of the run's services like the recorder but in a
//! process of its own (niced, its threads and the WebSocket clients' queues apart from every
//! node), stopped after them. It is no node of the supervisor: nothing waits on it, nothing
//! restarts it, and a viewer that dies costs the run nothing but the view.

use anyhow::Context;
use std::io::BufRead as _;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// What `invs-runtime view` prints on stdout once it serves (its first line).
pub const READY_PREFIX: &str = "live view: ws://";
/// How long the view may take to open its subscribers and bind its port.
const START_LIMIT: Duration = Duration::from_secs(20);

#[derive(Debug)]
pub struct ViewerChild {
    child: Child,
    /// The view's first line: where it serves.
    pub ready_line: String,
}

impl ViewerChild {
    /// Starts `exe --config CONFIG view --prefix PREFIX --addr ADDR` (stderr into
    /// `log_dir/viewer.log`) and waits until it serves.
    pub fn spawn(
        exe: &Path,
        config: &Path,
        prefix: &str,
        addr: SocketAddr,
        log_dir: &Path,
    ) -> anyhow::Result<Self> {
        let log_path = log_dir.join("viewer.log");
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("cannot create {}", log_path.display()))?;
        let mut cmd = Command::new(exe);
        cmd.arg("--config")
            .arg(config)
            .args(["view", "--prefix", prefix, "--addr", &addr.to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log);
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "info");
        }
        // SAFETY: prctl is a plain system call, async-signal-safe, touching no parent memory.
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(|| {
                // Dies with the run, as the nodes do.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("cannot start the live view ({})", exe.display()))?;
        let Some(stdout) = child.stdout.take() else {
            anyhow::bail!("the live view's stdout was not captured");
        };
        let (tx, rx) = crossbeam::channel::bounded::<String>(1);
        // Reads to the end, so the view never writes into a closed pipe.
        std::thread::Builder::new()
            .name("viewer-stdout".into())
            .spawn(move || {
                for line in std::io::BufReader::new(stdout)
                    .lines()
                    .map_while(Result::ok)
                {
                    let _ = tx.try_send(line);
                }
            })
            .context("cannot spawn the live view's stdout reader")?;
        match rx.recv_timeout(START_LIMIT) {
            Ok(line) if line.starts_with(READY_PREFIX) => {
                tracing::info!(pid = child.id(), "{line}");
                Ok(Self {
                    child,
                    ready_line: line,
                })
            }
            other => {
                let _ = child.kill();
                let _ = child.wait();
                let log = std::fs::read_to_string(&log_path).unwrap_or_default();
                let said = match other {
                    Ok(line) => format!("it said {line:?}"),
                    Err(crossbeam::channel::RecvTimeoutError::Disconnected) => {
                        "it exited".to_string()
                    }
                    Err(_) => format!("it did not serve within {} s", START_LIMIT.as_secs()),
                };
                anyhow::bail!(
                    "the live view on {addr} did not start ({said}); {}:\n{}",
                    log_path.display(),
                    log.trim_end()
                )
            }
        }
    }

    /// SIGTERM, then SIGKILL after 3 s.
    pub fn stop(mut self) {
        // SAFETY: a signal to our own child, whose pid we hold (not yet reaped).
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let t0 = std::time::Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        tracing::warn!("the live view did not stop on SIGTERM within 3 s; killed");
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
