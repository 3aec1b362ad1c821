//! Messages as plain bytes: what the recorder stores and the bridge sends over
//! the network. Sound because of the layout rules of this module's messages.

use super::{
    BaseCommand, BaseState, BridgeStatus, ControlStatus, FormationReference, GroundTruth,
    LaserScan, LeaderDetection, LeaderTrack, LocalisationPose, Message, Reference,
    RelativePoseEstimate, Tick,
};

/// A message whose bytes can be stored or sent and read back as they are.
///
/// # Safety
///
/// Implementors are `#[repr(C)]` with **no padding** (every byte of a value is
/// initialised, so viewing it as `[u8]` is defined), and **every bit pattern** of
/// `size_of::<Self>()` bytes is a valid value (only integers, floats, and arrays
/// and structs of them: no `bool`, no Rust enum, no pointer).
pub unsafe trait RawMessage: Message {}

// SAFETY: these are the messages of `interfaces::msg`, whose `message!` macro
// asserts at compile time that the fields' sizes add up to the struct's size (no
// implicit padding); its layout rules admit only integers and floats (codes and
// flags as integers, strings as byte arrays), so every bit pattern is valid.
unsafe impl RawMessage for LaserScan {}
unsafe impl RawMessage for LeaderDetection {}
unsafe impl RawMessage for BaseState {}
unsafe impl RawMessage for BaseCommand {}
unsafe impl RawMessage for LocalisationPose {}
unsafe impl RawMessage for RelativePoseEstimate {}
unsafe impl RawMessage for LeaderTrack {}
unsafe impl RawMessage for Reference {}
unsafe impl RawMessage for ControlStatus {}
unsafe impl RawMessage for Tick {}
unsafe impl RawMessage for GroundTruth {}
unsafe impl RawMessage for FormationReference {}
unsafe impl RawMessage for BridgeStatus {}

/// The bytes of `msg`, all `size_of::<T>()` of them.
pub fn raw_bytes<T: RawMessage>(msg: &T) -> &[u8] {
    // SAFETY: `T: RawMessage` has no padding, so all `size_of::<T>()` bytes behind
    // the reference are initialised; `u8` needs no alignment; the slice borrows
    // `msg` and cannot outlive it.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), size_of::<T>()) }
}

/// Writes `bytes`, which must be exactly `size_of::<T>()` long, into `out`;
/// false (and `out` untouched) if the length is wrong. The bytes may sit at any
/// alignment (a network buffer). After `true`, `out` holds a valid `T`.
pub fn raw_write<T: RawMessage>(bytes: &[u8], out: &mut std::mem::MaybeUninit<T>) -> bool {
    if bytes.len() != size_of::<T>() {
        return false;
    }
    // SAFETY: `out` has room for `size_of::<T>()` bytes and does not overlap
    // `bytes` (a shared borrow and an exclusive one); a `u8` copy needs no
    // alignment. `T: RawMessage` makes every bit pattern a valid `T`.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), out.as_mut_ptr().cast::<u8>(), bytes.len());
    }
    true
}

/// A fingerprint of `T`'s wire identity (type name and size), so two hosts
/// built from different message definitions refuse each other's bytes instead
/// of misreading them. FNV-1a, stable across builds and machines.
pub fn type_fingerprint<T: RawMessage>() -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let size = (size_of::<T>() as u64).to_le_bytes();
    for &b in T::TYPE_NAME.as_bytes().iter().chain(size.iter()) {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_survives_its_bytes_at_any_alignment() {
        let mut cmd = BaseCommand::default();
        cmd.header.stamp_ns = 42;
        cmd.header.seq = 7;
        let mut buffer = vec![0u8; size_of::<BaseCommand>() + 1];
        buffer[1..].copy_from_slice(raw_bytes(&cmd));
        let mut out = std::mem::MaybeUninit::<BaseCommand>::uninit();
        assert!(raw_write(&buffer[1..], &mut out));
        // SAFETY: raw_write returned true.
        let back = unsafe { out.assume_init() };
        assert_eq!(raw_bytes(&back), raw_bytes(&cmd));
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let cmd = BaseCommand::default();
        let bytes = raw_bytes(&cmd);
        let mut out = std::mem::MaybeUninit::<BaseCommand>::uninit();
        assert!(!raw_write(&bytes[1..], &mut out));
        let mut longer = bytes.to_vec();
        longer.push(0);
        assert!(!raw_write(&longer, &mut out));
    }

    #[test]
    fn fingerprints_tell_types_apart() {
        assert_ne!(
            type_fingerprint::<BaseState>(),
            type_fingerprint::<BaseCommand>()
        );
        assert_eq!(type_fingerprint::<Tick>(), type_fingerprint::<Tick>());
    }
}
