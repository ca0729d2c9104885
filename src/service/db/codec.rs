//! What the store keeps in its columns: time stamps and the binary blob formats.

use std::time::{SystemTime, UNIX_EPOCH};

use crate::geometry::Vec3;

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The current time as RFC 3339 UTC with milliseconds: `2025-01-31T12:34:56.789Z`.
pub fn now_rfc3339() -> String {
    rfc3339(SystemTime::now())
}

/// `t` as RFC 3339 UTC with milliseconds.
pub fn rfc3339(t: SystemTime) -> String {
    let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, day) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60,
        d.subsec_millis()
    )
}

/// Proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// Points as little-endian f32 x, y, z.
pub fn encode_points(points: &[Vec3]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 12);
    for p in points {
        for c in p.iter() {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
    }
    out
}

/// The inverse of [`encode_points`]; `None` when the length is not a multiple of 12.
pub fn decode_points(bytes: &[u8]) -> Option<Vec<Vec3>> {
    if bytes.len() % 12 != 0 {
        return None;
    }
    let f = decode_f32(bytes)?;
    Some(
        f.chunks_exact(3)
            .map(|c| Vec3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])))
            .collect(),
    )
}

/// Values as little-endian f32.
pub fn encode_f32(values: &[f64]) -> Vec<u8> {
    values
        .iter()
        .flat_map(|v| (*v as f32).to_le_bytes())
        .collect()
}

/// The inverse of [`encode_f32`]; `None` when the length is not a multiple of 4.
pub fn decode_f32(bytes: &[u8]) -> Option<Vec<f32>> {
    if bytes.len() % 4 != 0 {
        return None;
    }
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    )
}

/// Marker of "no vertex" in a `vertex_of_observation` blob.
const NO_VERTEX: u32 = u32::MAX;

/// Optional vertex indices as little-endian u32, [`NO_VERTEX`] for `None`.
pub fn encode_vertex_ids(ids: &[Option<u32>]) -> Vec<u8> {
    ids.iter()
        .flat_map(|v| v.unwrap_or(NO_VERTEX).to_le_bytes())
        .collect()
}

/// The inverse of [`encode_vertex_ids`].
pub fn decode_vertex_ids(bytes: &[u8]) -> Option<Vec<Option<u32>>> {
    if bytes.len() % 4 != 0 {
        return None;
    }
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .map(|v| (v != NO_VERTEX).then_some(v))
            .collect(),
    )
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex(&sha2::Sha256::digest(bytes))
}

/// Bytes as lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_of_known_instants() {
        assert_eq!(rfc3339(UNIX_EPOCH), "1970-01-01T00:00:00.000Z");
        let t = UNIX_EPOCH + std::time::Duration::from_millis(1_709_210_096_789);
        assert_eq!(rfc3339(t), "2024-02-29T12:34:56.789Z");
    }

    #[test]
    fn blobs_round_trip() {
        let p = vec![Vec3::new(1.0, -2.5, 3.25), Vec3::new(0.0, 0.5, -0.125)];
        assert_eq!(decode_points(&encode_points(&p)), Some(p));
        assert_eq!(decode_points(&[0; 5]), None);
        let ids = vec![Some(3), None, Some(0)];
        assert_eq!(decode_vertex_ids(&encode_vertex_ids(&ids)), Some(ids));
        assert_eq!(decode_f32(&encode_f32(&[0.5, 2.0])), Some(vec![0.5, 2.0]));
    }
}
