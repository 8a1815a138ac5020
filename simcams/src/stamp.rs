//! Pulse stamps: the fake GigE cameras write the pulse number of the trigger
//! a frame answers into its first 8 pixels (the 4 little-endian bytes, then
//! their complement as a check), so tests can verify, frame by frame, that
//! acquisition and the sync barrier put every frame in its own pulse's
//! frameset. The rest of the image is a gradient that moves with the pulse.

/// Fills `px` (rows of `width` mono8 pixels) and stamps `pulse`.
pub fn fill(px: &mut [u8], width: usize, pulse: u32) {
    let width = width.max(1);
    for (y, row) in px.chunks_mut(width).enumerate() {
        for (x, p) in row.iter_mut().enumerate() {
            *p = (x + y).wrapping_add(pulse as usize * 4) as u8;
        }
    }
    let b = pulse.to_le_bytes();
    let n = b.len().min(px.len());
    px[..n].copy_from_slice(&b[..n]);
    if px.len() >= 8 {
        for i in 0..4 {
            px[4 + i] = !b[i];
        }
    }
}

/// The pulse stamped into `px`, or `None` when there is no valid stamp.
pub fn read(px: &[u8]) -> Option<u32> {
    if px.len() < 8 {
        return None;
    }
    let ok = (0..4).all(|i| px[4 + i] == !px[i]);
    ok.then(|| u32::from_le_bytes([px[0], px[1], px[2], px[3]]))
}

#[cfg(test)]
mod tests {
    #[test]
    fn stamps_round_trip_and_reject_unstamped_images() {
        let mut px = vec![0u8; 64 * 4];
        for pulse in [0, 1, 255, 65_536, u32::MAX] {
            super::fill(&mut px, 64, pulse);
            assert_eq!(super::read(&px), Some(pulse));
        }
        assert_eq!(super::read(&[7u8; 64]), None);
        assert_eq!(super::read(&[1, 2, 3]), None);
    }
}
