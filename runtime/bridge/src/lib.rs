//! invs-bridge: the INVS runtime across hosts. zenoh carries the object-level services
//! between hosts (object lists with pose up, frame tick and global map down; point clouds
//! never) and, with live FL, the model traffic ([`fl`]: g down, w_k up, the edge's acks), iceoryx2 stays the transport inside each host, and every message that crosses is
//! signed with its sender's ed25519 key ([`envelope`]). [`netns`] runs a whole system on one
//! machine as K + 1 hosts in Linux network namespaces (`invs-runtime multihost`). [`ros2`] publishes
//! the global map as a ROS 2 topic by rmw_zenoh's conventions (`[network.ros2]`).
//!
//! Only this crate imports zenoh; the algorithm crates and invs-transport never do.

pub mod bridge;
pub mod cloud;
pub mod codec;
pub mod envelope;
pub mod fl;
pub mod link;
mod model_link;
pub mod netns;
pub mod report;
pub mod ros2;
