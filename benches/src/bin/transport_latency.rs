//! Cross-process and ping-pong latency harness of the INVS transport.
//!
//! `transport_latency cloud [-n N]`: a 28 000-point cloud (448 000 bytes + header) from this
//! process to a child process, through iceoryx2 (the project's points service) and through a
//! Unix domain socket, side by side in one run; each both with a busy-waiting receiver and with
//! a blocking one (iceoryx2 event / blocking `read`). One-way latency = receiver's
//! CLOCK_MONOTONIC at receipt − sender's stamp just before `send`/`write` (the cloud is already
//! complete in the sender's memory: for iceoryx2 in the loaned sample, for the socket in a
//! buffer).
//!
//! `transport_latency pingpong [-i N]` and `transport_latency event [-i N]`: the methodology of
//! iceoryx2's own `benchmarks/publish-subscribe` and `benchmarks/event` (two threads pinned to
//! cores 0 and 1 bounce a message; latency = total time / (2 · iterations)), run for a plain
//! iceoryx2 setup configured like theirs (`[u8]` 8 KB, buffer 1; raw Notifier/Listener) and
//! for the project's transport (ObjectList + FrameHeader via `invs_transport`;
//! notify + WaitSet wake-up as the nodes do), in the same run.

use iceoryx2::prelude::*;
use invs_msgs::{FrameHeader, Point, mono_now_ns};
use invs_transport::{self as transport, Domain};
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CLOUD_POINTS: usize = 28_000;

fn pin(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays within it; pid 0 = this thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

fn hist() -> hdrhistogram::Histogram<u64> {
    hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3).unwrap()
}

fn summary(h: &hdrhistogram::Histogram<u64>) -> String {
    format!(
        "{} {:.2} {:.2} {:.2} {:.2}",
        h.len(),
        h.value_at_quantile(0.5) as f64 / 1e3,
        h.value_at_quantile(0.9) as f64 / 1e3,
        h.value_at_quantile(0.99) as f64 / 1e3,
        h.max() as f64 / 1e3
    )
}

fn arg_n(args: &[String], flag: &str, default: u64) -> u64 {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> anyhow::Result<()> {
    set_log_level(LogLevel::Error);
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("cloud") => cloud(arg_n(&args, "-n", 2000)),
        Some("child") => child(&args[2], &args[3], args[4].parse()?),
        Some("pingpong") => pingpong(arg_n(&args, "-i", 1_000_000)),
        Some("event") => event(arg_n(&args, "-i", 50_000)),
        _ => {
            eprintln!("usage: transport_latency cloud [-n N] | pingpong [-i N] | event [-i N]");
            Ok(())
        }
    }
}

// ---------------------------------------------------------------- cloud: iceoryx2 vs UDS

fn cloud(n: u64) -> anyhow::Result<()> {
    pin(0);
    println!(
        "one-way latency of a {CLOUD_POINTS}-point cloud ({} bytes), {n} samples each, µs",
        CLOUD_POINTS * 16
    );
    println!(
        "{:<34} {:>6} {:>9} {:>9} {:>9} {:>9}",
        "transport", "n", "p50", "p90", "p99", "max"
    );
    let mut p50 = Vec::new();
    for mode in ["iox2-busy", "uds-busy", "iox2-event", "uds-blocking"] {
        let line = run_cloud(mode, n)?;
        let f: Vec<&str> = line.split_whitespace().collect();
        println!(
            "{:<34} {:>6} {:>9} {:>9} {:>9} {:>9}",
            mode, f[0], f[1], f[2], f[3], f[4]
        );
        p50.push(f[1].parse::<f64>().unwrap_or(f64::NAN));
    }
    println!(
        "p50 ratio UDS / iceoryx2: busy-wait {:.1}x, blocking {:.1}x",
        p50[1] / p50[0],
        p50[3] / p50[2]
    );
    Ok(())
}

fn run_cloud(mode: &str, n: u64) -> anyhow::Result<String> {
    let exe = std::env::current_exe()?;
    let tag = format!(
        "invsbench_{}_{}_",
        std::process::id(),
        mono_now_ns() % 1_000_000
    );
    if mode.starts_with("iox2") {
        let domain = Domain::new(&tag)?;
        let node = domain.node("bench_tx", false)?;
        let out = transport::points_outlet(&node, 0, CLOUD_POINTS)?;
        let child = Command::new(&exe)
            .args(["child", mode, &tag, &n.to_string()])
            .stdout(Stdio::piped())
            .spawn()?;
        // Wait for the subscriber (and its listener) to connect.
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            let s = out.raw_publisher().loan_slice_uninit(CLOUD_POINTS)?;
            let mut s = s.write_from_fn(|_| Point::default());
            s.user_header_mut().frame = u64::MAX;
            if s.send()? > 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(200));
        for i in 0..n + 20 {
            // The nodes' operation: loan, fill in order, send + notify.
            let (mut s, ()) = out.loan_slice_with(CLOUD_POINTS, |w| {
                for j in 0..CLOUD_POINTS {
                    w.push(Point::new(j as f32, i as f32, 0.5, 1.0));
                }
            })?;
            *s.user_header_mut() = FrameHeader {
                count: CLOUD_POINTS as u32,
                ..FrameHeader::new(1, i, 0)
            };
            s.user_header_mut().send_ns = mono_now_ns();
            s.send()?;
            std::thread::sleep(Duration::from_micros(1500));
        }
        let o = child.wait_with_output()?;
        Ok(String::from_utf8_lossy(&o.stdout).trim().to_string())
    } else {
        let path = std::env::temp_dir().join(format!("{tag}.sock"));
        let _ = std::fs::remove_file(&path);
        let listener = UnixListener::bind(&path)?;
        let child = Command::new(&exe)
            .args(["child", mode, path.to_str().unwrap(), &n.to_string()])
            .stdout(Stdio::piped())
            .spawn()?;
        let (mut sock, _) = listener.accept()?;
        let mut buf = vec![0u8; 8 + CLOUD_POINTS * 16];
        for i in 0..n + 20 {
            for (j, c) in buf[8..].chunks_exact_mut(16).enumerate() {
                c[..4].copy_from_slice(&(j as f32).to_le_bytes());
                c[4..8].copy_from_slice(&(i as f32).to_le_bytes());
            }
            buf[..8].copy_from_slice(&mono_now_ns().to_le_bytes());
            sock.write_all(&buf)?;
            std::thread::sleep(Duration::from_micros(1500));
        }
        drop(sock);
        let o = child.wait_with_output()?;
        let _ = std::fs::remove_file(&path);
        Ok(String::from_utf8_lossy(&o.stdout).trim().to_string())
    }
}

fn child(mode: &str, where_: &str, n: u64) -> anyhow::Result<()> {
    pin(1);
    let mut h = hist();
    let warmup = 20;
    let mut seen = 0u64;
    match mode {
        "iox2-busy" | "iox2-event" => {
            let domain = Domain::new(where_)?;
            let node = domain.node("bench_rx", false)?;
            let inp = transport::points_inlet(&node, 0)?;
            let mut sum = 0f32;
            let last = n + warmup - 1;
            let mut idle = Instant::now();
            'outer: loop {
                if mode == "iox2-event" {
                    let _ = inp
                        .listener()
                        .timed_wait(|_| {}, Duration::from_millis(500));
                }
                while let Some(s) = inp.raw_subscriber().receive()? {
                    let now = mono_now_ns();
                    idle = Instant::now();
                    let hd = *s.user_header();
                    if hd.frame == u64::MAX {
                        continue;
                    }
                    // Touch the cloud as a consumer would (first and last point).
                    let p = s.payload();
                    sum += p[0].y_m + p[p.len() - 1].x_m;
                    seen += 1;
                    if hd.frame >= warmup {
                        h.saturating_record(now.saturating_sub(hd.send_ns).max(1));
                    }
                    if hd.frame >= last {
                        break 'outer;
                    }
                }
                // A lost sample must not hang the benchmark.
                if idle.elapsed() > Duration::from_secs(3) {
                    break;
                }
            }
            std::hint::black_box((sum, seen));
        }
        _ => {
            let mut sock = UnixStream::connect(where_)?;
            let busy = mode == "uds-busy";
            sock.set_nonblocking(busy)?;
            let mut buf = vec![0u8; 8 + CLOUD_POINTS * 16];
            while seen < n + warmup {
                let mut got = 0;
                while got < buf.len() {
                    match sock.read(&mut buf[got..]) {
                        Ok(0) => anyhow::bail!("sender closed early"),
                        Ok(k) => got += k,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::hint::spin_loop()
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
                let now = mono_now_ns();
                let sent = u64::from_le_bytes(buf[..8].try_into().unwrap());
                seen += 1;
                if seen > warmup {
                    h.saturating_record(now.saturating_sub(sent).max(1));
                }
            }
        }
    }
    println!("{}", summary(&h));
    Ok(())
}

// ---------------------------------------------------------------- ping-pong, iceoryx2 method

fn pingpong(iterations: u64) -> anyhow::Result<()> {
    println!("ping-pong, 2 threads pinned to cores 0/1, busy-wait; latency = total/(2·iterations)");
    for variant in [
        "iceoryx2 [u8] 8192 B, their QoS",
        "project points service + FrameHeader, 8192 B",
    ] {
        let prefix = format!(
            "invspp_{}_{}_",
            std::process::id(),
            mono_now_ns() % 1_000_000
        );
        let barrier = std::sync::Barrier::new(3);
        let project = variant.starts_with("project");
        let mut elapsed = Duration::ZERO;
        std::thread::scope(|sc| -> anyhow::Result<()> {
            for side in 0..2u32 {
                let prefix = prefix.clone();
                let barrier = &barrier;
                sc.spawn(move || {
                    pin(side as usize);
                    if project {
                        pp_project(&prefix, side, iterations, barrier).unwrap()
                    } else {
                        pp_raw(&prefix, side, iterations, barrier).unwrap()
                    }
                });
            }
            barrier.wait(); // ports ready
            let t0 = Instant::now();
            barrier.wait(); // done
            elapsed = t0.elapsed();
            Ok(())
        })?;
        println!(
            "{variant:<40} iterations {iterations}, {:.3} s, latency {:.0} ns",
            elapsed.as_secs_f64(),
            elapsed.as_nanos() as f64 / (2.0 * iterations as f64)
        );
    }
    Ok(())
}

fn raw_pubsub(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>,
> {
    node.service_builder(&ServiceName::new(name)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(1)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))
}

fn pp_raw(prefix: &str, side: u32, it: u64, barrier: &std::sync::Barrier) -> anyhow::Result<()> {
    let d = Domain::new(prefix)?;
    let node = d.node(&format!("pp{side}"), false)?;
    let a2b = raw_pubsub(&node, "a2b")?;
    let b2a = raw_pubsub(&node, "b2a")?;
    let (tx, rx) = if side == 0 {
        (&a2b, &b2a)
    } else {
        (&b2a, &a2b)
    };
    let publisher = tx
        .publisher_builder()
        .initial_max_slice_len(8192)
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let subscriber = rx
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    std::thread::sleep(Duration::from_millis(100));
    barrier.wait();
    for _ in 0..it {
        if side == 0 {
            // SAFETY: bytes are valid for any content; like the reference, nothing is written.
            let s = unsafe { publisher.loan_slice_uninit(8192)?.assume_init() };
            s.send()?;
            while subscriber.receive()?.is_none() {}
        } else {
            while subscriber.receive()?.is_none() {}
            // SAFETY: as above.
            let s = unsafe { publisher.loan_slice_uninit(8192)?.assume_init() };
            s.send()?;
        }
    }
    barrier.wait();
    Ok(())
}

fn pp_project(
    prefix: &str,
    side: u32,
    it: u64,
    barrier: &std::sync::Barrier,
) -> anyhow::Result<()> {
    // The project's points service (QoS, user header, layout attribute) with 512 points =
    // 8192 bytes, the reference payload size.
    const N: usize = 512;
    let d = Domain::new(prefix)?;
    let node = d.node(&format!("pp{side}"), false)?;
    let out = transport::points_outlet(&node, side, N)?;
    let inp = transport::points_inlet(&node, 1 - side)?;
    std::thread::sleep(Duration::from_millis(100));
    barrier.wait();
    let send = |i: u64| -> anyhow::Result<()> {
        // SAFETY: as in the reference benchmark, the payload is sent as loaned (no content is
        // written or read: the transport alone is measured); the header is written in full.
        let mut s = unsafe { out.raw_publisher().loan_slice_uninit(N)?.assume_init() };
        *s.user_header_mut() = FrameHeader {
            count: N as u32,
            send_ns: mono_now_ns(),
            ..FrameHeader::new(1, i, 0)
        };
        s.send()?;
        Ok(())
    };
    for i in 0..it {
        if side == 0 {
            send(i)?;
            while inp.raw_subscriber().receive()?.is_none() {}
        } else {
            while inp.raw_subscriber().receive()?.is_none() {}
            send(i)?;
        }
    }
    barrier.wait();
    Ok(())
}

// ---------------------------------------------------------------- event wake-up

fn event(iterations: u64) -> anyhow::Result<()> {
    println!(
        "event ping-pong, 2 threads pinned to cores 0/1, blocking wait; latency = total/(2·iterations)"
    );
    for variant in [
        "iceoryx2 Notifier/Listener blocking_wait",
        "project notify + WaitSet wake-up",
    ] {
        let prefix = format!(
            "invsev_{}_{}_",
            std::process::id(),
            mono_now_ns() % 1_000_000
        );
        let barrier = std::sync::Barrier::new(3);
        let project = variant.starts_with("project");
        let mut elapsed = Duration::ZERO;
        std::thread::scope(|sc| -> anyhow::Result<()> {
            for side in 0..2u32 {
                let prefix = prefix.clone();
                let barrier = &barrier;
                sc.spawn(move || {
                    pin(side as usize);
                    ev_side(&prefix, side, iterations, barrier, project).unwrap()
                });
            }
            barrier.wait();
            let t0 = Instant::now();
            barrier.wait();
            elapsed = t0.elapsed();
            Ok(())
        })?;
        println!(
            "{variant:<42} iterations {iterations}, {:.3} s, latency {:.2} µs",
            elapsed.as_secs_f64(),
            elapsed.as_nanos() as f64 / (2.0 * iterations as f64) / 1e3
        );
    }
    Ok(())
}

fn ev_side(
    prefix: &str,
    side: u32,
    it: u64,
    barrier: &std::sync::Barrier,
    project: bool,
) -> anyhow::Result<()> {
    let d = Domain::new(prefix)?;
    let node = d.node(&format!("ev{side}"), false)?;
    let ev = |name: &str| {
        node.service_builder(&ServiceName::new(name).unwrap())
            .event()
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
    };
    let (a2b, b2a) = (ev("a2b")?, ev("b2a")?);
    let (tx, rx) = if side == 0 {
        (&a2b, &b2a)
    } else {
        (&b2a, &a2b)
    };
    let notifier = tx
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let listener = rx
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _g = ws
        .attach_notification(&listener)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    std::thread::sleep(Duration::from_millis(100));
    barrier.wait();
    let wait = || -> anyhow::Result<()> {
        if project {
            let mut got = false;
            while !got {
                ws.wait_and_process_once(|_| CallbackProgression::Continue)
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                listener
                    .try_wait(|_| got = true)
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            }
        } else {
            let mut got = false;
            while !got {
                listener
                    .blocking_wait(|_| got = true)
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            }
        }
        Ok(())
    };
    for _ in 0..it {
        if side == 0 {
            notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            wait()?;
        } else {
            wait()?;
            notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        }
    }
    barrier.wait();
    Ok(())
}
