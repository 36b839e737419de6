//! K + 1 hosts on one machine: Linux network namespaces joined by veth pairs on one /24
//! (a bridge device in the edge's namespace, one veth pair to each vehicle's), created with
//! `ip` as root. Names carry a fixed prefix and the creating process's pid, so a set left by
//! a killed run is recognised (its pid is gone) and removed at the next start; a live run's
//! set is removed when its [`Hosts`] is dropped (the end of the run, Ctrl-C, an error).
//! Traffic stays inside: the namespaces have no route to anything but each other.

use std::process::Command;

/// Every namespace this runtime creates starts with this.
pub const NS_PREFIX: &str = "invsmh";
/// The hosts' /24 (edge .1, vehicle k .(10 + k)); private to the namespaces of one run.
pub const SUBNET: &str = "10.231.0";
/// The edge's zenoh port.
pub const ZENOH_PORT: u16 = 7447;

#[derive(Debug, thiserror::Error)]
pub enum NetnsError {
    #[error(
        "multihost needs root (it creates network namespaces and veth pairs with `ip`); run it \
         as root, e.g. `sudo target/release/invs-runtime multihost …`"
    )]
    NotRoot,
    #[error("cannot run `ip {args}`: {source}")]
    Spawn {
        args: String,
        source: std::io::Error,
    },
    #[error("`ip {args}` failed: {stderr}")]
    Failed { args: String, stderr: String },
}

/// True when this process runs as root.
pub fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() == 0 }
}

fn ip(args: &[&str]) -> Result<String, NetnsError> {
    let joined = args.join(" ");
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|source| NetnsError::Spawn {
            args: joined.clone(),
            source,
        })?;
    if !out.status.success() {
        return Err(NetnsError::Failed {
            args: joined,
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The names of the network namespaces that exist.
pub fn list() -> Result<Vec<String>, NetnsError> {
    Ok(ip(&["netns", "list"])?
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect())
}

/// The pid in `invsmh-<pid>-<host>`, if the name is ours.
pub fn owner_pid(name: &str) -> Option<i32> {
    let rest = name.strip_prefix(NS_PREFIX)?.strip_prefix('-')?;
    rest.split('-').next()?.parse().ok()
}

fn alive(pid: i32) -> bool {
    // Signal 0 checks existence; EPERM still means it exists.
    // SAFETY: kill with signal 0 sends nothing.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Removes the namespaces of runs whose process is gone; the names removed.
pub fn clean_stale() -> Result<Vec<String>, NetnsError> {
    let mut removed = Vec::new();
    for n in list()? {
        if let Some(pid) = owner_pid(&n)
            && !alive(pid)
        {
            match ip(&["netns", "delete", &n]) {
                Ok(_) => removed.push(n),
                Err(e) => tracing::warn!("cannot remove stale namespace {n}: {e}"),
            }
        }
    }
    Ok(removed)
}

/// One host of the run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Host {
    /// `edge` or `vehicle_<k>`.
    pub name: String,
    pub netns: String,
    pub address: String,
}

/// The namespaces of a run; removed on drop.
#[derive(Debug)]
pub struct Hosts {
    pub edge: Host,
    pub vehicles: Vec<Host>,
}

impl Hosts {
    /// Creates the edge's namespace (bridge `br0`, the /24's .1) and one per vehicle (veth
    /// `eth0`, .(10 + k)), all up with loopback. Refuses without root.
    pub fn create(k: u32) -> Result<Self, NetnsError> {
        if !is_root() {
            return Err(NetnsError::NotRoot);
        }
        let pid = std::process::id();
        let host = |name: String, tag: &str, last: u32| Host {
            name,
            netns: format!("{NS_PREFIX}-{pid}-{tag}"),
            address: format!("{SUBNET}.{last}"),
        };
        let hosts = Self {
            edge: host("edge".into(), "edge", 1),
            vehicles: (0..k)
                .map(|v| host(format!("vehicle_{v}"), &format!("v{v}"), 10 + v))
                .collect(),
        };
        // From here on a failure drops `hosts`, which removes what was made.
        let e = hosts.edge.netns.clone();
        ip(&["netns", "add", &e])?;
        ip(&["-n", &e, "link", "set", "lo", "up"])?;
        ip(&["-n", &e, "link", "add", "br0", "type", "bridge"])?;
        let cidr = format!("{}/24", hosts.edge.address);
        ip(&["-n", &e, "addr", "add", &cidr, "dev", "br0"])?;
        ip(&["-n", &e, "link", "set", "br0", "up"])?;
        for (v, h) in hosts.vehicles.iter().enumerate() {
            let n = &h.netns;
            ip(&["netns", "add", n])?;
            ip(&["-n", n, "link", "set", "lo", "up"])?;
            let end = format!("v{v}");
            ip(&[
                "-n", &e, "link", "add", &end, "type", "veth", "peer", "name", "eth0", "netns", n,
            ])?;
            ip(&["-n", &e, "link", "set", &end, "master", "br0", "up"])?;
            let cidr = format!("{}/24", h.address);
            ip(&["-n", n, "addr", "add", &cidr, "dev", "eth0"])?;
            ip(&["-n", n, "link", "set", "eth0", "up"])?;
        }
        Ok(hosts)
    }

    pub fn all(&self) -> impl Iterator<Item = &Host> {
        std::iter::once(&self.edge).chain(self.vehicles.iter())
    }

    /// The edge's zenoh endpoint (`tcp/10.231.0.1:7447`).
    pub fn edge_endpoint(&self) -> String {
        format!("tcp/{}:{ZENOH_PORT}", self.edge.address)
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Vehicles first: deleting a namespace deletes its veth end and so the pair.
        for h in self
            .vehicles
            .iter()
            .rev()
            .chain(std::iter::once(&self.edge))
        {
            if let Err(e) = ip(&["netns", "delete", &h.netns]) {
                tracing::debug!("cannot remove namespace {}: {e}", h.netns);
            }
        }
    }
}

/// The cloud link's /24 (cloud .1, edge e .(10 + e)); each edge's own hosts keep [`SUBNET`]
/// in their own namespaces.
pub const CLOUD_SUBNET: &str = "10.232.0";

/// The cloud host of a multi-edge run: its namespace (bridge `br0`, [`CLOUD_SUBNET`].1);
/// removed on drop. Each edge's run links its edge host to it ([`link_to_cloud`]).
#[derive(Debug)]
pub struct CloudHost {
    pub netns: String,
    pub address: String,
}

impl CloudHost {
    pub fn create() -> Result<Self, NetnsError> {
        if !is_root() {
            return Err(NetnsError::NotRoot);
        }
        let h = Self {
            netns: format!("{NS_PREFIX}-{}-cloud", std::process::id()),
            address: format!("{CLOUD_SUBNET}.1"),
        };
        let n = h.netns.clone();
        ip(&["netns", "add", &n])?;
        ip(&["-n", &n, "link", "set", "lo", "up"])?;
        ip(&["-n", &n, "link", "add", "br0", "type", "bridge"])?;
        ip(&[
            "-n",
            &n,
            "addr",
            "add",
            &format!("{}/24", h.address),
            "dev",
            "br0",
        ])?;
        ip(&["-n", &n, "link", "set", "br0", "up"])?;
        Ok(h)
    }

    /// The cloud's zenoh endpoint.
    pub fn endpoint(&self, port: u16) -> String {
        format!("tcp/{}:{port}", self.address)
    }
}

impl Drop for CloudHost {
    fn drop(&mut self) {
        if let Err(e) = ip(&["netns", "delete", &self.netns]) {
            tracing::debug!("cannot remove namespace {}: {e}", self.netns);
        }
    }
}

/// The cloud-side name of edge e's veth (`ip -n CLOUD link set e<e> down` drops its link).
pub fn cloud_link_name(e: u32) -> String {
    format!("e{e}")
}

/// Joins edge e's host (namespace `edge_netns`) to the cloud's `br0`: a veth pair, `cloud0`
/// with [`CLOUD_SUBNET`].(10 + e) on the edge's side. It goes with the edge's namespace.
pub fn link_to_cloud(edge_netns: &str, cloud_netns: &str, e: u32) -> Result<(), NetnsError> {
    let end = cloud_link_name(e);
    ip(&[
        "-n",
        edge_netns,
        "link",
        "add",
        "cloud0",
        "type",
        "veth",
        "peer",
        "name",
        &end,
        "netns",
        cloud_netns,
    ])?;
    ip(&[
        "-n",
        cloud_netns,
        "link",
        "set",
        &end,
        "master",
        "br0",
        "up",
    ])?;
    let cidr = format!("{CLOUD_SUBNET}.{}/24", 10 + e);
    ip(&["-n", edge_netns, "addr", "add", &cidr, "dev", "cloud0"])?;
    ip(&["-n", edge_netns, "link", "set", "cloud0", "up"])?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn our_names_carry_the_owner_pid() {
        assert_eq!(owner_pid("invsmh-1234-edge"), Some(1234));
        assert_eq!(owner_pid("invsmh-77-v3"), Some(77));
        assert_eq!(owner_pid("invsmhx-1-edge"), None);
        assert_eq!(owner_pid("other-1-edge"), None);
        assert!(alive(std::process::id() as i32));
    }
}
