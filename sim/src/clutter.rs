//! Static roadside objects between the kerb and the buildings: posts, hedges and low walls,
//! kiosks and bins.
//!
//! In a scene of roads, buildings and vehicles only, anything between car and building height
//! is a car, and a detector trained there may score a real street's hedges and posts as cars.
//! These objects are boxes like the buildings (the LiDAR, the occlusion test and the renderer
//! treat them as buildings) and are never labelled. Measured once: a KITTI cloud trained among
//! them did worse on the real KITTI frame (`results/kitti_cloud_clutter/README.md`).

use crate::building::Building;
use glam::Vec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One kind of object: its share of the objects and its size ranges (m).
struct Kind {
    share: f32,
    length_m: [f32; 2],
    depth_m: [f32; 2],
    height_m: [f32; 2],
}

const KINDS: [Kind; 3] = [
    // Posts: street lights, signs, trees' trunks.
    Kind {
        share: 0.35,
        length_m: [0.15, 0.4],
        depth_m: [0.15, 0.4],
        height_m: [2.5, 8.0],
    },
    // Hedges and low walls, often car-sized.
    Kind {
        share: 0.35,
        length_m: [1.5, 8.0],
        depth_m: [0.4, 1.2],
        height_m: [0.5, 2.0],
    },
    // Kiosks, bins, shelters, parked trailers.
    Kind {
        share: 0.30,
        length_m: [0.6, 3.0],
        depth_m: [0.6, 2.0],
        height_m: [0.8, 2.6],
    },
];
/// Clear space kept to the road's edge and to the buildings.
const KERB_GAP_M: f32 = 0.3;
const BUILDING_GAP_M: f32 = 0.2;
const ITEM_GAP_M: f32 = 0.3;

/// Axis-aligned half extents of a rectangle whose heading is a multiple of 90°.
fn axis_half(half: Vec2, yaw_rad: f32) -> Vec2 {
    if yaw_rad.cos().abs() > 0.5 {
        half
    } else {
        Vec2::new(half.y, half.x)
    }
}

fn overlaps(c: Vec2, h: Vec2, other_c: Vec2, other_h: Vec2, margin: f32) -> bool {
    let d = (c - other_c).abs();
    d.x < h.x + other_h.x + margin && d.y < h.y + other_h.y + margin
}

/// About `per_100m` objects per 100 m of each long side of every road rectangle
/// (`Map::road_rects`: centre, half extents, heading, headings multiples of 90°), in the
/// `setback_m` strip to the buildings; one that would touch a road, a building or another
/// object is left out. Deterministic in `seed`.
pub fn roadside_clutter(
    roads: &[(Vec2, Vec2, f32)],
    buildings: &[Building],
    setback_m: f32,
    per_100m: f32,
    seed: u64,
) -> Vec<Building> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC107_7E12);
    let road_boxes: Vec<(Vec2, Vec2)> = roads
        .iter()
        .map(|&(c, h, yaw)| (c, axis_half(h, yaw)))
        .collect();
    let mut out: Vec<Building> = Vec::new();
    for &(c, half, yaw) in roads {
        let along = Vec2::from_angle(yaw);
        let side_normal = along.perp();
        for side in [-1.0f32, 1.0] {
            let expected = per_100m * 2.0 * half.x / 100.0;
            let n = expected.floor() as usize + usize::from(rng.random::<f32>() < expected.fract());
            for _ in 0..n {
                let u: f32 = rng.random();
                let kind = KINDS
                    .iter()
                    .scan(0.0, |acc, k| {
                        *acc += k.share;
                        Some((*acc, k))
                    })
                    .find(|(acc, _)| u < *acc)
                    .map_or(&KINDS[KINDS.len() - 1], |(_, k)| k);
                let (len, depth, height) = (kind.length_m, kind.depth_m, kind.height_m);
                let l = rng.random_range(len[0]..=len[1]);
                let d = rng.random_range(depth[0]..=depth[1]);
                let h = rng.random_range(height[0]..=height[1]);
                let room = setback_m - KERB_GAP_M - BUILDING_GAP_M - d;
                if room <= 0.0 {
                    continue;
                }
                let lateral = half.y + KERB_GAP_M + rng.random_range(0.0..=room) + 0.5 * d;
                let t = rng.random_range(-half.x..=half.x);
                let centre = c + along * t + side_normal * (side * lateral);
                let item_half = axis_half(Vec2::new(0.5 * l, 0.5 * d), yaw);
                let blocked = road_boxes
                    .iter()
                    .any(|&(rc, rh)| overlaps(centre, item_half, rc, rh, KERB_GAP_M))
                    || buildings
                        .iter()
                        .any(|b| overlaps(centre, item_half, b.center, b.half, BUILDING_GAP_M))
                    || out
                        .iter()
                        .any(|o| overlaps(centre, item_half, o.center, o.half, ITEM_GAP_M));
                if !blocked {
                    out.push(Building {
                        center: centre,
                        half: item_half,
                        height_m: h,
                    });
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight_road() -> Vec<(Vec2, Vec2, f32)> {
        // 200 m east-west road, 7 m wide, and a north-south one crossing it.
        vec![
            (Vec2::ZERO, Vec2::new(100.0, 3.5), 0.0),
            (
                Vec2::ZERO,
                Vec2::new(100.0, 3.5),
                std::f32::consts::FRAC_PI_2,
            ),
        ]
    }

    #[test]
    fn objects_stand_between_kerb_and_buildings_and_apart() {
        let roads = straight_road();
        let wall = Building {
            center: Vec2::new(30.0, 3.5 + 6.0 + 5.0),
            half: Vec2::new(10.0, 5.0),
            height_m: 12.0,
        };
        let items = roadside_clutter(&roads, std::slice::from_ref(&wall), 6.0, 12.0, 7);
        // 4 sides × 200 m × 12 per 100 m = 96 expected, less those refused.
        assert!((50..=100).contains(&items.len()), "{} items", items.len());
        for (i, b) in items.iter().enumerate() {
            for &(rc, rh, yaw) in &roads {
                assert!(!overlaps(b.center, b.half, rc, axis_half(rh, yaw), 0.29));
            }
            assert!(!overlaps(b.center, b.half, wall.center, wall.half, 0.19));
            // Within the 6 m setback of one road (the junction's corners are within both).
            let near = b.center.abs().min_element() - 3.5;
            assert!(near <= 6.0, "{b:?} is {near} m from the kerb");
            for o in &items[i + 1..] {
                assert!(!overlaps(b.center, b.half, o.center, o.half, 0.29));
            }
        }
        let car_like = items
            .iter()
            .filter(|b| (0.5..=2.0).contains(&b.height_m) && b.half.max_element() > 0.75)
            .count();
        assert!(car_like > 5, "{car_like} car-sized hedges or walls");
    }

    #[test]
    fn same_seed_same_objects_and_no_room_no_objects() {
        let roads = straight_road();
        let a = roadside_clutter(&roads, &[], 5.0, 10.0, 3);
        let b = roadside_clutter(&roads, &[], 5.0, 10.0, 3);
        assert_eq!(a.len(), b.len());
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| x.center == y.center && x.half == y.half)
        );
        assert_ne!(
            roadside_clutter(&roads, &[], 5.0, 10.0, 4)[0].center,
            a[0].center
        );
        assert!(roadside_clutter(&roads, &[], 0.5, 10.0, 3).is_empty());
        assert!(roadside_clutter(&roads, &[], 5.0, 0.0, 3).is_empty());
    }
}
