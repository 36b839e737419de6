//! What a fleet of K vehicles needs of the machine and of iceoryx2, checked at start, and what a
//! running domain uses: nodes, services, shared memory, open files. The per-service limits
//! (subscribers, publishers, nodes, buffers: the QoS table in `lib.rs`) do not grow with K —
//! each vehicle has its own services, and the shared ones are read by vehicles only with live
//! FL, whose fleet is at most [`invs_msgs::MAX_FL_VEHICLES`]. What grows with K is the number
//! of services and nodes, the shared memory behind them and the open files of the processes
//! that host many vehicles (a fleet process) or read them all (the edge).

use crate::{Domain, IpcService, TransportError};
use iceoryx2::prelude::*;
use invs_msgs::MAX_VEHICLES;

/// Open files a process needs per vehicle it hosts (a noise-model fleet: the vehicle's node,
/// its seen subscriber and object-list publisher with their segments and event sockets).
/// Measured (`/proc/PID/fd`, `scale` on the city grid): 32.5 per hosted vehicle.
pub const FILES_PER_HOSTED_VEHICLE: u64 = 36;
/// Open files a process needs per vehicle it reads or serves (the edge: a list subscriber and
/// listener; the world: a seen or cloud publisher and notifier). Measured: 16 per vehicle.
pub const FILES_PER_READ_VEHICLE: u64 = 18;
/// Open files of a node besides its per-vehicle ports.
pub const OPEN_FILES_BASE: u64 = 256;

/// A start-time limit that a fleet exceeds.
#[derive(Debug, thiserror::Error)]
pub enum LimitError {
    #[error(
        "{vehicles} vehicles exceed the messages' limit MAX_VEHICLES = {MAX_VEHICLES} \
         (runtime/msgs: the map header's per-vehicle arrays)"
    )]
    Vehicles { vehicles: usize },
    #[error(
        "{vehicles} vehicles in one process need about {need} open files, but the hard limit \
         RLIMIT_NOFILE is {hard} (`ulimit -Hn`); raise it or host fewer vehicles per process \
         (a fleet process can also host fewer vehicles: \
         `[runtime] fleet_vehicles_per_process`)"
    )]
    OpenFiles {
        vehicles: usize,
        need: u64,
        hard: u64,
    },
}

/// Open files a process that hosts or reads `vehicles` vehicles needs, at `per_vehicle` each
/// ([`FILES_PER_HOSTED_VEHICLE`], [`FILES_PER_READ_VEHICLE`]).
pub fn open_files_needed(vehicles: usize, per_vehicle: u64) -> u64 {
    OPEN_FILES_BASE.saturating_add(per_vehicle.saturating_mul(vehicles as u64))
}

/// Checks `vehicles` against [`MAX_VEHICLES`] and raises this process's soft RLIMIT_NOFILE to
/// what it needs at `per_vehicle` files each (at most the hard limit; a need above the hard
/// limit is an error naming it). Returns the soft limit now in force.
pub fn prepare_for_vehicles(vehicles: usize, per_vehicle: u64) -> Result<u64, LimitError> {
    if vehicles > MAX_VEHICLES {
        return Err(LimitError::Vehicles { vehicles });
    }
    let need = open_files_needed(vehicles, per_vehicle);
    let (soft, hard) = open_files_limit();
    if need <= soft {
        return Ok(soft);
    }
    if need > hard {
        return Err(LimitError::OpenFiles {
            vehicles,
            need,
            hard,
        });
    }
    let lim = libc::rlimit {
        rlim_cur: need as libc::rlim_t,
        rlim_max: hard as libc::rlim_t,
    };
    // SAFETY: setrlimit with a valid, initialised rlimit of this process.
    if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &lim) } != 0 {
        return Err(LimitError::OpenFiles {
            vehicles,
            need,
            hard: soft,
        });
    }
    Ok(need)
}

/// This process's RLIMIT_NOFILE: (soft, hard).
pub fn open_files_limit() -> (u64, u64) {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into a valid rlimit.
    unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) };
    (lim.rlim_cur, lim.rlim_max)
}

/// What a running domain uses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DomainUsage {
    /// Live iceoryx2 nodes of the prefix.
    pub nodes: usize,
    /// iceoryx2 services of the prefix (a data service and its event service count as two).
    pub services: usize,
    /// Files of the prefix in `/dev/shm` and their bytes (the services' shared memory).
    pub shm_files: usize,
    pub shm_bytes: u64,
    /// `/dev/shm`'s size and free bytes (statvfs).
    pub shm_total_bytes: u64,
    pub shm_free_bytes: u64,
}

/// Counts the domain's nodes, services and shared memory.
pub fn domain_usage(domain: &Domain) -> Result<DomainUsage, TransportError> {
    let nodes = domain.list_nodes()?.iter().filter(|n| n.2).count();
    let mut services = 0usize;
    IpcService::list(&domain.config, |_| {
        services += 1;
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ServiceList(e.into()))?;
    let (shm_files, shm_bytes) = shm_of_prefix(&domain.prefix);
    let (shm_total_bytes, shm_free_bytes) = statvfs_bytes("/dev/shm");
    Ok(DomainUsage {
        nodes,
        services,
        shm_files,
        shm_bytes,
        shm_total_bytes,
        shm_free_bytes,
    })
}

fn shm_of_prefix(prefix: &str) -> (usize, u64) {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return (0, 0);
    };
    let mut n = 0;
    let mut bytes = 0;
    for e in dir.flatten() {
        if e.file_name().to_string_lossy().starts_with(prefix) {
            n += 1;
            // Allocated blocks, not the apparent size: segments are sparse until written.
            use std::os::unix::fs::MetadataExt;
            bytes += e.metadata().map(|m| m.blocks() * 512).unwrap_or(0);
        }
    }
    (n, bytes)
}

fn statvfs_bytes(path: &str) -> (u64, u64) {
    let Ok(c) = std::ffi::CString::new(path) else {
        return (0, 0);
    };
    // SAFETY: a zeroed statvfs is a valid out-parameter; `c` is a valid C string.
    let mut st: libc::statvfs = unsafe { core::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return (0, 0);
    }
    let f = st.f_frsize as u64;
    (st.f_blocks as u64 * f, st.f_bavail as u64 * f)
}

/// Open files of process `pid` (`/proc/PID/fd`), or None when it cannot be read.
pub fn open_files_of(pid: u32) -> Option<usize> {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .ok()
        .map(|d| d.count())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleet_beyond_the_messages_is_refused_naming_the_limit() {
        let e = prepare_for_vehicles(MAX_VEHICLES + 1, FILES_PER_READ_VEHICLE)
            .unwrap_err()
            .to_string();
        assert!(e.contains("MAX_VEHICLES = 1024"), "{e}");
        // 16 vehicles fit any machine's default limit (1024 soft).
        let need = open_files_needed(16, FILES_PER_READ_VEHICLE);
        assert!(prepare_for_vehicles(16, FILES_PER_READ_VEHICLE).unwrap() >= need);
        assert_eq!(open_files_needed(0, 36), OPEN_FILES_BASE);
        // Beyond any hard limit: refused naming RLIMIT_NOFILE.
        let e = prepare_for_vehicles(MAX_VEHICLES, u64::MAX / 4096)
            .unwrap_err()
            .to_string();
        assert!(e.contains("RLIMIT_NOFILE"), "{e}");
    }

    #[test]
    fn a_domain_counts_its_nodes_services_and_memory() {
        let prefix = format!("invs_ut_lim_{}_", std::process::id());
        let d = Domain::new(&prefix).unwrap();
        let node = d.node("ut_limits", false).unwrap();
        let _out = crate::objects_outlet(&node, 0).unwrap();
        let u = domain_usage(&d).unwrap();
        assert_eq!(u.nodes, 1);
        assert_eq!(
            u.services, 2,
            "the objects data service and its event service"
        );
        assert!(u.shm_files > 0 && u.shm_bytes > 0, "{u:?}");
        assert!(u.shm_total_bytes >= u.shm_free_bytes);
        assert!(open_files_of(std::process::id()).is_some_and(|n| n > 0));
    }
}
