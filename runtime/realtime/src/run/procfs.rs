//! The /proc readers of the orchestration, in one place: resident memory and its parts
//! (`/proc/PID/status`, `/proc/PID/maps`), CPU time and nice value (`/proc/PID/stat`) and the
//! load average (`/proc/loadavg`). Each returns `None` where the file or field is missing (a
//! process that is gone, another kernel).

/// A process's resident memory and its parts, from `/proc/PID/status` (kB).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Resident {
    /// VmRSS: the sum of the three below.
    pub rss_kb: u64,
    pub anon_kb: u64,
    pub file_kb: u64,
    pub shmem_kb: u64,
    /// Size of the process's shared mappings of `/dev/shm` (from `/proc/PID/maps`): the most
    /// that touching them can add to `shmem_kb`.
    pub shm_mapped_kb: u64,
}

impl Resident {
    /// Parses the text of `/proc/PID/status`; `None` without a VmRSS line (a kernel thread, a
    /// zombie). A missing part (kernels before 4.5) reads 0.
    pub fn parse(status: &str) -> Option<Self> {
        let mut r = Resident::default();
        let mut rss = None;
        for l in status.lines() {
            let Some((key, rest)) = l.split_once(':') else {
                continue;
            };
            let field = match key {
                "VmRSS" => &mut r.rss_kb,
                "RssAnon" => &mut r.anon_kb,
                "RssFile" => &mut r.file_kb,
                "RssShmem" => &mut r.shmem_kb,
                _ => continue,
            };
            let Some(kb) = rest.split_whitespace().next().and_then(|v| v.parse().ok()) else {
                continue;
            };
            *field = kb;
            if key == "VmRSS" {
                rss = Some(kb);
            }
        }
        rss.map(|_| r)
    }
}

/// Total size (kB) of the shared mappings of `/dev/shm` files in the text of `/proc/PID/maps`.
pub fn shm_mapped_kb(maps: &str) -> u64 {
    let mut bytes = 0u64;
    for l in maps.lines() {
        let mut f = l.split_whitespace();
        let (Some(range), Some(perms)) = (f.next(), f.next()) else {
            continue;
        };
        // Offset, device and inode come before the path.
        let path = f.nth(3).unwrap_or("");
        if !(path.starts_with("/dev/shm/") && perms.ends_with('s')) {
            continue;
        }
        let Some((a, b)) = range.split_once('-') else {
            continue;
        };
        if let (Ok(a), Ok(b)) = (u64::from_str_radix(a, 16), u64::from_str_radix(b, 16)) {
            bytes += b.saturating_sub(a);
        }
    }
    bytes / 1024
}

/// Resident memory of a process and its parts.
pub fn resident(pid: u32) -> Option<Resident> {
    let mut r = Resident::parse(&std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?)?;
    r.shm_mapped_kb = std::fs::read_to_string(format!("/proc/{pid}/maps"))
        .map(|m| shm_mapped_kb(&m))
        .unwrap_or(0);
    Some(r)
}

/// VmRSS of a process in kB.
pub fn rss_kb(pid: u32) -> Option<u64> {
    resident(pid).map(|r| r.rss_kb)
}

/// User + system CPU time of a process in ns (`/proc/PID/stat` fields 14 and 15).
pub fn cpu_ns(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may hold spaces; the fields after it are plain numbers.
    let rest = &s[s.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = if hz > 0 { hz as u64 } else { 100 };
    Some(ticks * (1_000_000_000 / hz))
}

/// The nice value of a process (`/proc/PID/stat` field 19).
pub fn nice_of(pid: u32) -> Option<i32> {
    stat_field(pid, 19)
}

/// Field `n` (1-based, as stat(5) numbers them; n ≥ 3) of /proc/PID/stat, parsed. Counted
/// after the command's closing parenthesis, which may itself hold spaces.
fn stat_field<T: std::str::FromStr>(pid: u32, n: usize) -> Option<T> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    s[s.rfind(')')? + 1..]
        .split_whitespace()
        .nth(n - 3)?
        .parse()
        .ok()
}

/// Its real-time priority (1–99 under SCHED_FIFO or SCHED_RR, 0 under the normal
/// scheduler), from /proc/PID/stat.
pub fn rt_priority_of(pid: u32) -> Option<u32> {
    stat_field(pid, 40)
}

/// First field of /proc/loadavg.
pub fn load_avg_1m() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}
