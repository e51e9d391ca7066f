//! Settings tables whose errors name the key: a type error deep inside a controller's,
//! estimator's or scene's table says which key it is about ("`kf.p0`: invalid type: ...").

/// Prefixes the key of an error message from a nested settings table: an error about
/// `` `p0` `` becomes one about `` `kf.p0` ``.
pub fn nested(prefix: &str, message: String) -> String {
    match message.strip_prefix('`') {
        Some(rest) => format!("`{prefix}.{rest}"),
        None => format!("`{prefix}`: {message}"),
    }
}

/// An error raised at `path` inside a settings table, reworded to name the key:
/// "`kf.p0`: invalid type: ...". Errors at the root (unknown or missing fields, which serde
/// already names) are kept as they are.
pub fn keyed_error<E: serde::de::Error>(path: serde_path_to_error::Path, error: E) -> E {
    let path = path.to_string();
    if path == "." {
        return error;
    }
    // A nested error already keyed relative to `path`.
    E::custom(nested(&path, error.to_string()))
}

/// Implements `Deserialize` for a settings struct derived with `#[serde(remote = "Self")]`,
/// so that a type error inside it names the key ("`omega_u_px`: invalid length 0, expected
/// an array of length 2") wherever the table is deserialized from.
macro_rules! deserialize_naming_keys {
    ($t:ty) => {
        impl<'de> serde::Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                let mut track = serde_path_to_error::Track::new();
                let result = <$t>::deserialize(serde_path_to_error::Deserializer::new(
                    deserializer,
                    &mut track,
                ));
                result.map_err(|e| $crate::settings::keys::keyed_error(track.path(), e))
            }
        }
    };
}
pub(crate) use deserialize_naming_keys;
