//! RIHS01 type hashes (REP 2011), the `<type_hash>` of rmw_zenoh's key expressions: sha256
//! over the type description as rosidl_generator_type_description serializes it — the type's
//! fields and every type it references (sorted by name), default values left out — in Python's
//! `json.dumps(d, separators=(', ', ': '), ensure_ascii=True)` form, hex, prefixed `RIHS01_`.
//!
//! The description is the JSON rosidl writes next to each type (`type_description_msg` of
//! `share/<pkg>/msg/<Type>.json`), embedded here for the one type the bridge publishes:
//! [`MARKER_ARRAY_DESCRIPTION`], whose hash [`marker_array`] computes when the bridge starts.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// `visualization_msgs/msg/MarkerArray` with Marker's texture and mesh_file fields (the
/// definition invs-record's `ros2` profile encodes), and its eleven referenced types.
pub const MARKER_ARRAY_DESCRIPTION: &str = include_str!("visualization_msgs_MarkerArray.json");

/// Why a type description could not be hashed.
#[derive(Debug, thiserror::Error)]
pub enum TypeHashError {
    #[error("the type description is not rosidl's JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("the type description has a non-ASCII name {0:?}")]
    NotAscii(String),
    #[error("the referenced types are not {want:?} (what {top} uses, sorted by name) but {got:?}")]
    References {
        top: String,
        want: Vec<String>,
        got: Vec<String>,
    },
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FieldType {
    pub type_id: u8,
    pub capacity: u64,
    pub string_capacity: u64,
    pub nested_type_name: String,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Field {
    pub name: String,
    #[serde(rename = "type")]
    pub ty: FieldType,
    /// Not hashed.
    #[serde(default)]
    pub default_value: String,
}

#[derive(Debug, Clone, Deserialize)]
pub struct IndividualType {
    pub type_name: String,
    pub fields: Vec<Field>,
}

/// A `type_description_interfaces/msg/TypeDescription` as JSON.
#[derive(Debug, Clone, Deserialize)]
pub struct TypeDescription {
    pub type_description: IndividualType,
    pub referenced_type_descriptions: Vec<IndividualType>,
}

// What is hashed: the same records without `default_value`, fields in the declared order.
#[derive(Serialize)]
struct HashedField<'a> {
    name: &'a str,
    #[serde(rename = "type")]
    ty: &'a FieldType,
}

#[derive(Serialize)]
struct HashedType<'a> {
    type_name: &'a str,
    fields: Vec<HashedField<'a>>,
}

#[derive(Serialize)]
struct Hashed<'a> {
    type_description: HashedType<'a>,
    referenced_type_descriptions: Vec<HashedType<'a>>,
}

fn hashed(t: &IndividualType) -> HashedType<'_> {
    HashedType {
        type_name: &t.type_name,
        fields: t
            .fields
            .iter()
            .map(|f| HashedField {
                name: &f.name,
                ty: &f.ty,
            })
            .collect(),
    }
}

/// serde_json's compact output with Python's default-style separators `", "` and `": "`.
struct PythonSeparators;

impl serde_json::ser::Formatter for PythonSeparators {
    fn begin_array_value<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first { Ok(()) } else { w.write_all(b", ") }
    }

    fn begin_object_key<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first { Ok(()) } else { w.write_all(b", ") }
    }

    fn begin_object_value<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b": ")
    }
}

impl TypeDescription {
    pub fn parse(json: &str) -> Result<Self, TypeHashError> {
        Ok(serde_json::from_str(json)?)
    }

    /// The bytes that are hashed: the description as rosidl's `calculate_type_hash` dumps it.
    pub fn canonical_json(&self) -> Result<String, TypeHashError> {
        let all = std::iter::once(&self.type_description).chain(&self.referenced_type_descriptions);
        for t in all {
            let names = std::iter::once(&t.type_name).chain(
                t.fields
                    .iter()
                    .flat_map(|f| [&f.name, &f.ty.nested_type_name]),
            );
            if let Some(n) = names.into_iter().find(|n| !n.is_ascii()) {
                // ensure_ascii would escape it; no ROS 2 type name or field has one.
                return Err(TypeHashError::NotAscii(n.clone()));
            }
        }
        self.check_references()?;
        let h = Hashed {
            type_description: hashed(&self.type_description),
            referenced_type_descriptions: self
                .referenced_type_descriptions
                .iter()
                .map(hashed)
                .collect(),
        };
        let mut out = Vec::with_capacity(8 * 1024);
        let mut ser = serde_json::Serializer::with_formatter(&mut out, PythonSeparators);
        h.serialize(&mut ser)?;
        Ok(String::from_utf8(out).expect("serde_json writes UTF-8"))
    }

    /// `RIHS01_<sha256 hex>`.
    pub fn rihs01(&self) -> Result<String, TypeHashError> {
        let digest = Sha256::digest(self.canonical_json()?.as_bytes());
        let mut s = String::with_capacity(7 + 64);
        s.push_str("RIHS01_");
        for b in digest {
            s.push_str(&format!("{b:02x}"));
        }
        Ok(s)
    }

    /// The referenced types are exactly the nested types reachable from the top type, sorted
    /// by name (as rosidl's `extract_full_type_description` makes them): a description with a
    /// type missing or extra would hash to something no ROS 2 node uses.
    fn check_references(&self) -> Result<(), TypeHashError> {
        let by_name: std::collections::BTreeMap<&str, &IndividualType> = self
            .referenced_type_descriptions
            .iter()
            .map(|t| (t.type_name.as_str(), t))
            .collect();
        let mut reached = std::collections::BTreeSet::new();
        let mut queue: Vec<&str> = nested(&self.type_description).collect();
        while let Some(n) = queue.pop() {
            if reached.insert(n.to_string())
                && let Some(t) = by_name.get(n)
            {
                queue.extend(nested(t));
            }
        }
        let got: Vec<String> = self
            .referenced_type_descriptions
            .iter()
            .map(|t| t.type_name.clone())
            .collect();
        let want: Vec<String> = reached.into_iter().collect();
        if got != want {
            return Err(TypeHashError::References {
                top: self.type_description.type_name.clone(),
                want,
                got,
            });
        }
        Ok(())
    }
}

fn nested(t: &IndividualType) -> impl Iterator<Item = &str> {
    t.fields
        .iter()
        .map(|f| f.ty.nested_type_name.as_str())
        .filter(|n| !n.is_empty())
}

/// The RIHS01 hash of `visualization_msgs/msg/MarkerArray`, from the embedded description.
pub fn marker_array() -> Result<String, TypeHashError> {
    TypeDescription::parse(MARKER_ARRAY_DESCRIPTION)?.rihs01()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hashes rosidl generated for ROS 2 Kilted (visualization_msgs 5.5,
    /// `marker_array__description.c` / `marker__description.c` and the EXPECTED_HASH of each
    /// referenced type there): every one recomputed from the embedded description.
    const KNOWN: [(&str, &str); 13] = [
        (
            "visualization_msgs/msg/MarkerArray",
            "86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
        ),
        (
            "visualization_msgs/msg/Marker",
            "45b13ccf791f225962bf74e746f9644518855d783a6f42ba0cc14fde2b4f3ce0",
        ),
        (
            "builtin_interfaces/msg/Duration",
            "e8d009f659816f758b75334ee1a9ca5b5c0b859843261f14c7f937349599d93b",
        ),
        (
            "builtin_interfaces/msg/Time",
            "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
        ),
        (
            "geometry_msgs/msg/Point",
            "6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
        ),
        (
            "geometry_msgs/msg/Pose",
            "d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
        ),
        (
            "geometry_msgs/msg/Quaternion",
            "8a765f66778c8ff7c8ab94afcc590a2ed5325a1d9a076ffff38fbce36f458684",
        ),
        (
            "geometry_msgs/msg/Vector3",
            "cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
        ),
        (
            "sensor_msgs/msg/CompressedImage",
            "15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
        ),
        (
            "std_msgs/msg/ColorRGBA",
            "77a7a5b9ae477306097665106e0413ba74440245b1f3d0c6d6405fe5c7813fe8",
        ),
        (
            "std_msgs/msg/Header",
            "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
        ),
        (
            "visualization_msgs/msg/MeshFile",
            "7710ece15a148fb7c9b546364cfb215bb06098087bd6394fe5b73a493508f8c4",
        ),
        (
            "visualization_msgs/msg/UVCoordinate",
            "f27f7ed21fe360c6066944f856b801a0c0d1e94e815b6886444b42d90b196a26",
        ),
    ];

    /// The sub-description of one type of the embedded file: that type on top, what it
    /// reaches below it (rosidl's `extract_subinterface`).
    fn sub(full: &TypeDescription, name: &str) -> TypeDescription {
        let all: Vec<&IndividualType> = std::iter::once(&full.type_description)
            .chain(&full.referenced_type_descriptions)
            .collect();
        let top = all.iter().find(|t| t.type_name == name).unwrap();
        let mut reached = std::collections::BTreeSet::new();
        let mut queue: Vec<String> = nested(top).map(str::to_string).collect();
        while let Some(n) = queue.pop() {
            if reached.insert(n.clone()) {
                let t = all.iter().find(|t| t.type_name == n).unwrap();
                queue.extend(nested(t).map(str::to_string));
            }
        }
        TypeDescription {
            type_description: (*top).clone(),
            referenced_type_descriptions: reached
                .iter()
                .map(|n| (*all.iter().find(|t| &t.type_name == n).unwrap()).clone())
                .collect(),
        }
    }

    #[test]
    fn the_marker_array_hash_is_rosidls_and_so_is_every_nested_types() {
        assert_eq!(marker_array().unwrap(), format!("RIHS01_{}", KNOWN[0].1));
        let full = TypeDescription::parse(MARKER_ARRAY_DESCRIPTION).unwrap();
        assert_eq!(full.referenced_type_descriptions.len(), 12);
        for (name, hex) in KNOWN {
            assert_eq!(
                sub(&full, name).rihs01().unwrap(),
                format!("RIHS01_{hex}"),
                "{name}"
            );
        }
    }

    #[test]
    fn the_hashed_text_is_pythons_json_dumps_without_default_values() {
        let full = TypeDescription::parse(MARKER_ARRAY_DESCRIPTION).unwrap();
        let q = sub(&full, "geometry_msgs/msg/Quaternion");
        // w's default 1.0 is in the file and not in what is hashed.
        assert_eq!(q.type_description.fields[3].default_value, "1.0");
        let text = q.canonical_json().unwrap();
        assert!(
            text.starts_with(
                "{\"type_description\": {\"type_name\": \"geometry_msgs/msg/Quaternion\", \
                 \"fields\": [{\"name\": \"x\", \"type\": {\"type_id\": 11, \"capacity\": 0, \
                 \"string_capacity\": 0, \"nested_type_name\": \"\"}}, "
            ),
            "{text}"
        );
        assert!(
            text.ends_with("}]}, \"referenced_type_descriptions\": []}"),
            "{text}"
        );
        assert!(!text.contains("default_value"));
    }

    #[test]
    fn a_changed_field_or_a_missing_reference_changes_or_refuses_the_hash() {
        let mut d = TypeDescription::parse(MARKER_ARRAY_DESCRIPTION).unwrap();
        let good = d.rihs01().unwrap();
        // float32 → float64 of ColorRGBA.r: another type, another hash.
        let c = d
            .referenced_type_descriptions
            .iter_mut()
            .find(|t| t.type_name == "std_msgs/msg/ColorRGBA")
            .unwrap();
        c.fields[0].ty.type_id = 11;
        assert_ne!(d.rihs01().unwrap(), good);
        // A default value is not part of the hash.
        let mut d = TypeDescription::parse(MARKER_ARRAY_DESCRIPTION).unwrap();
        d.referenced_type_descriptions[0].fields[0].default_value = "7".into();
        assert_eq!(d.rihs01().unwrap(), good);
        // Without Header (which Marker and CompressedImage use) it is refused.
        d.referenced_type_descriptions
            .retain(|t| t.type_name != "std_msgs/msg/Header");
        assert!(matches!(
            d.rihs01().unwrap_err(),
            TypeHashError::References { .. }
        ));
    }
}
