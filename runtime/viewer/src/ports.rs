//! The live view's subscriptions: vehicle k's cloud and object list, the truth and the global
//! map, each with the service's own bounded, overwriting buffer (transport's QoS), and only
//! the newest sample of each taken per wake-up.

use invs_record::view::log_time_ns;
use invs_record::{Stream, bytes_of, bytes_of_slice};
use invs_transport::{self as transport, IpcService, TransportError};

pub(crate) struct Ports {
    points: Vec<transport::PointsInlet>,
    objects: Vec<transport::ObjectsInlet>,
    truth: transport::TruthInlet,
    map: transport::MapInlet,
}

impl Ports {
    pub fn open(
        node: &iceoryx2::node::Node<IpcService>,
        vehicles: u32,
    ) -> Result<Self, TransportError> {
        Ok(Self {
            points: (0..vehicles)
                .map(|k| transport::points_inlet(node, k))
                .collect::<Result<_, _>>()?,
            objects: (0..vehicles)
                .map(|k| transport::objects_inlet(node, k))
                .collect::<Result<_, _>>()?,
            truth: transport::truth_inlet(node)?,
            // The 2-sample buffer of the monitor and outside clients, not the EDFL labellers'
            // deep queue: a viewer wants the newest map only.
            map: transport::map_inlet(node)?,
        })
    }

    pub fn listeners(&self) -> Vec<&iceoryx2::port::listener::Listener<IpcService>> {
        let mut l: Vec<_> = self.points.iter().map(|p| p.listener()).collect();
        l.extend(self.objects.iter().map(|p| p.listener()));
        l.extend([self.truth.listener(), self.map.listener()]);
        l
    }

    /// Hands the newest sample of each service to `f` (stream, log time, header bytes,
    /// payload bytes) and releases it; how many older ones were passed over.
    pub fn take_newest(&self, mut f: impl FnMut(Stream, u64, &[u8], &[u8])) -> u64 {
        let mut older = 0u64;
        for (k, inlet) in self.points.iter().enumerate() {
            if let Ok(n) = inlet.receive_newest() {
                older += n.older as u64;
                if let Some(s) = n.sample {
                    let h = s.user_header();
                    let pts = s.payload();
                    let n = (h.count as usize).min(pts.len());
                    f(
                        Stream::Points(k as u32),
                        log_time_ns(h.capture_ns, h.send_ns),
                        bytes_of(h),
                        bytes_of_slice(&pts[..n]),
                    );
                }
            }
        }
        for (k, inlet) in self.objects.iter().enumerate() {
            if let Ok(n) = inlet.receive_newest() {
                older += n.older as u64;
                if let Some(s) = n.sample {
                    let h = s.user_header();
                    let log = log_time_ns(h.capture_ns, h.send_ns);
                    f(
                        Stream::Objects(k as u32),
                        log,
                        bytes_of(h),
                        bytes_of(s.payload()),
                    );
                }
            }
        }
        if let Ok(n) = self.truth.receive_newest() {
            older += n.older as u64;
            if let Some(s) = n.sample {
                let h = s.user_header();
                let log = log_time_ns(h.capture_ns, h.send_ns);
                f(Stream::Truth, log, bytes_of(h), bytes_of(s.payload()));
            }
        }
        if let Ok(n) = self.map.receive_newest() {
            older += n.older as u64;
            if let Some(s) = n.sample {
                let h = s.user_header();
                let log = log_time_ns(h.capture_ns, h.send_ns);
                f(Stream::GlobalMap, log, bytes_of(h), bytes_of(s.payload()));
            }
        }
        older
    }
}
