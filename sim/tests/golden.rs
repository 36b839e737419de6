//! The shipped scenarios' output is pinned: hashes of their first frames and of a later one
//! (after respawns) were recorded before per-instance sizes existed. A config without
//! `[traffic.sizes]` must keep producing these exact bytes (the same RNG draws in the same
//! order), so every result computed on these scenarios stays reproducible.

mod common;

use invs_sim::World;

/// FNV-1a, 64 bit: small, stable across platforms and Rust versions.
struct Fnv(u64);

impl Fnv {
    fn eat(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01B3);
        }
    }
}

/// Hash of frames 0..3 and frame 200: every point's bits, every vehicle's metadata and the
/// world truth.
fn frames_hash(mut w: World) -> u64 {
    let mut h = Fnv(0xCBF2_9CE4_8422_2325);
    let mut cloud = Vec::new();
    for frame in 0..=200u32 {
        if frame < 3 || frame == 200 {
            for k in 0..w.num_intelligent() {
                w.scan_into(k, &mut cloud);
                for p in &cloud {
                    for v in p {
                        h.eat(&v.to_bits().to_le_bytes());
                    }
                }
                h.eat(
                    serde_json::to_string(&w.vehicle_meta(k))
                        .unwrap()
                        .as_bytes(),
                );
            }
            h.eat(serde_json::to_string(&w.world_truth()).unwrap().as_bytes());
        }
        w.step();
    }
    h.0
}

#[test]
fn shipped_scenarios_produce_their_recorded_bytes() {
    let golden: [(&str, u64); 5] = [
        ("smoke", 0x20cd_4718_f06e_1d02),
        ("crossroad", 0xcce8_4e83_0e63_cc06),
        ("crossroad_val", 0x2709_15e6_8283_44e1),
        ("pretrain", 0x8601_7c6e_9016_f493),
        ("pretrain_sedans", 0x402f_09d9_ae3f_bbeb),
    ];
    let mut wrong = Vec::new();
    for (name, want) in golden {
        let got = frames_hash(common::world(name));
        if got != want {
            wrong.push(format!("{name}: {got:#018x} (recorded {want:#018x})"));
        }
    }
    assert!(wrong.is_empty(), "output changed:\n{}", wrong.join("\n"));
}
