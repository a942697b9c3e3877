//! Value-block codecs: OpenVDB's per-node mask compression analysis
//! (`io::MaskCompress`), zlib, Blosc 1 frames (LZ4 + byte shuffle) and
//! IEEE binary16 halves (through the `half` crate). Pure functions on byte slices; no I/O.

/// Per-node metadata byte: no inactive values, or all are +background.
pub(super) const NO_MASK_OR_INACTIVE_VALS: u8 = 0;
/// All inactive values are −background.
pub(super) const NO_MASK_AND_MINUS_BG: u8 = 1;
/// All inactive values equal one other value `v0` (stored).
pub(super) const NO_MASK_AND_ONE_INACTIVE_VAL: u8 = 2;
/// A selection mask picks +background (bit set) or −background.
pub(super) const MASK_AND_NO_INACTIVE_VALS: u8 = 3;
/// A selection mask picks background (bit set) or `v0` (stored).
pub(super) const MASK_AND_ONE_INACTIVE_VAL: u8 = 4;
/// A selection mask picks `v1` (bit set) or `v0` (both stored).
pub(super) const MASK_AND_TWO_INACTIVE_VALS: u8 = 5;
/// More than two distinct inactive values: all values are stored.
pub(super) const NO_MASK_AND_ALL_VALS: u8 = 6;

/// Value equality for mask compression. OpenVDB uses `==`
/// (`math::isExactlyEqual`); we compare bits, which differs only for ±0 and
/// NaN and keeps those exact through a round trip. Every reader
/// reconstructs the same values either way.
#[inline]
fn same(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits()
}

#[inline]
fn bit(mask: &[u64], n: usize) -> bool {
    mask[n >> 6] >> (n & 63) & 1 == 1
}

/// The result of OpenVDB's `MaskCompress` analysis of one node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct MaskCompress {
    /// The metadata byte (0..=6).
    pub meta: u8,
    /// `inactiveVal[0]`, `inactiveVal[1]` in OpenVDB's sense: for metas
    /// 3/4/5 the selection mask bit is set where a value equals `[1]`.
    pub inactive: [f32; 2],
}

/// Classifies the inactive values of a node as OpenVDB's `MaskCompress`
/// does: `values` is the node's value table (child slots hold 0), slots set
/// in `child_mask` are skipped.
pub(super) fn mask_compress(values: &[f32], value_mask: &[u64], child_mask: Option<&[u64]>, background: f32) -> MaskCompress {
    let mut inactive = [background; 2];
    let mut unique = 0usize;
    for (idx, &val) in values.iter().enumerate() {
        if unique >= 3 {
            break;
        }
        if bit(value_mask, idx) || child_mask.is_some_and(|c| bit(c, idx)) {
            continue;
        }
        let seen = (unique > 0 && same(val, inactive[0])) || (unique > 1 && same(val, inactive[1]));
        if !seen {
            if unique < 2 {
                inactive[unique] = val;
            }
            unique += 1;
        }
    }
    let minus_bg = -background;
    let mut meta = NO_MASK_OR_INACTIVE_VALS;
    if unique == 1 {
        if !same(inactive[0], background) {
            meta = if same(inactive[0], minus_bg) { NO_MASK_AND_MINUS_BG } else { NO_MASK_AND_ONE_INACTIVE_VAL };
        }
    } else if unique == 2 {
        if !same(inactive[0], background) && !same(inactive[1], background) {
            meta = MASK_AND_TWO_INACTIVE_VALS;
        } else if same(inactive[1], background) {
            meta = if same(inactive[0], minus_bg) { MASK_AND_NO_INACTIVE_VALS } else { MASK_AND_ONE_INACTIVE_VAL };
        } else {
            // inactive[0] is the background: swap so that [1] is.
            inactive.swap(0, 1);
            meta = if same(inactive[0], minus_bg) { MASK_AND_NO_INACTIVE_VALS } else { MASK_AND_ONE_INACTIVE_VAL };
        }
    } else if unique > 2 {
        meta = NO_MASK_AND_ALL_VALS;
    }
    MaskCompress { meta, inactive }
}

/// Selection mask for metas 3/4/5: bit set for inactive slots whose value
/// equals `inactive[1]` (child slots included, compared as stored: 0).
pub(super) fn selection_mask(values: &[f32], value_mask: &[u64], inactive1: f32, out: &mut Vec<u64>) {
    out.clear();
    out.resize(values.len().div_ceil(64), 0);
    for (idx, &v) in values.iter().enumerate() {
        if !bit(value_mask, idx) && same(v, inactive1) {
            out[idx >> 6] |= 1u64 << (idx & 63);
        }
    }
}

// ---------------------------------------------------------------- zlib

/// zlib-compresses `raw` at the default level (OpenVDB's `Z_DEFAULT_COMPRESSION`).
pub(super) fn zlib_compress(raw: &[u8]) -> Vec<u8> {
    use std::io::Write as _;
    let mut enc = flate2::write::ZlibEncoder::new(Vec::with_capacity(raw.len() / 2 + 64), flate2::Compression::default());
    // Writing to a Vec cannot fail.
    enc.write_all(raw).expect("write to Vec");
    enc.finish().expect("finish to Vec")
}

/// Inflates a zlib stream into exactly `out.len()` bytes.
pub(super) fn zlib_decompress(data: &[u8], out: &mut [u8]) -> Result<(), String> {
    let mut d = flate2::Decompress::new(true);
    match d.decompress(data, out, flate2::FlushDecompress::Finish) {
        Ok(flate2::Status::StreamEnd) if d.total_out() as usize == out.len() => Ok(()),
        Ok(flate2::Status::StreamEnd) => Err(format!("zlib stream gave {} bytes, expected {}", d.total_out(), out.len())),
        Ok(_) => Err(format!("zlib stream does not end within {} bytes of output", out.len())),
        Err(e) => Err(format!("zlib: {e}")),
    }
}

// ---------------------------------------------------------------- blosc

const BLOSC_VERSION_FORMAT: u8 = 2;
const BLOSC_LZ4_VERSION_FORMAT: u8 = 1;
const BLOSC_DOSHUFFLE: u8 = 0x1;
const BLOSC_MEMCPYED: u8 = 0x2;
const BLOSC_DOBITSHUFFLE: u8 = 0x4;
const BLOSC_FUTURE_FLAG: u8 = 0x8;
const BLOSC_DONT_SPLIT: u8 = 0x10;
const BLOSC_LZ4_FORMAT: u8 = 1;
const BLOSC_ZLIB_FORMAT: u8 = 3;
const BLOSC_HEADER: usize = 16;
const BLOSC_MIN_BUFFERSIZE: usize = 128;
const BLOSC_MAX_SPLITS: usize = 16;

/// Byte shuffle of one block (c-blosc `shuffle_generic`): byte `j` of
/// element `i` goes to `j * n + i`; a trailing partial element is copied.
fn shuffle(typesize: usize, src: &[u8], dst: &mut [u8]) {
    let n = src.len() / typesize;
    for j in 0..typesize {
        for i in 0..n {
            dst[j * n + i] = src[i * typesize + j];
        }
    }
    let rem = n * typesize;
    dst[rem..].copy_from_slice(&src[rem..]);
}

fn unshuffle(typesize: usize, src: &[u8], dst: &mut [u8]) {
    let n = src.len() / typesize;
    for i in 0..n {
        for j in 0..typesize {
            dst[i * typesize + j] = src[j * n + i];
        }
    }
    let rem = n * typesize;
    dst[rem..].copy_from_slice(&src[rem..]);
}

fn blosc_header(flags: u8, typesize: u8, nbytes: usize, blocksize: usize, ctbytes: usize) -> [u8; BLOSC_HEADER] {
    let mut h = [0u8; BLOSC_HEADER];
    h[0] = BLOSC_VERSION_FORMAT;
    h[1] = BLOSC_LZ4_VERSION_FORMAT;
    h[2] = flags;
    h[3] = typesize;
    h[4..8].copy_from_slice(&(nbytes as u32).to_le_bytes());
    h[8..12].copy_from_slice(&(blocksize as u32).to_le_bytes());
    h[12..16].copy_from_slice(&(ctbytes as u32).to_le_bytes());
    h
}

/// Compresses `raw` into one Blosc 1 frame the way OpenVDB asks c-blosc to
/// (LZ4, byte shuffle, `typesize` 4, one block spanning the input), except
/// that blocks are not split into per-byte streams (flag `0x10`). Inputs
/// under 128 bytes, and inputs that do not shrink, become a "memcpyed"
/// frame (header plus the raw bytes), as c-blosc does.
pub(super) fn blosc_compress(raw: &[u8], typesize: usize, shuffled: &mut Vec<u8>) -> Vec<u8> {
    let n = raw.len();
    let base_flags = BLOSC_DOSHUFFLE | BLOSC_DONT_SPLIT | (BLOSC_LZ4_FORMAT << 5);
    let memcpyed = |blocksize: usize| {
        let mut f = Vec::with_capacity(BLOSC_HEADER + n);
        f.extend_from_slice(&blosc_header(base_flags | BLOSC_MEMCPYED, typesize as u8, n, blocksize, n + BLOSC_HEADER));
        f.extend_from_slice(raw);
        f
    };
    // c-blosc's compute_blocksize with a forced block size of `n`.
    let blocksize = if n < typesize { 1 } else { n / typesize * typesize };
    if n < BLOSC_MIN_BUFFERSIZE {
        return memcpyed(blocksize);
    }
    let nblocks = n.div_ceil(blocksize);
    let mut frame = Vec::with_capacity(n + BLOSC_HEADER);
    frame.extend_from_slice(&[0u8; BLOSC_HEADER]);
    frame.resize(BLOSC_HEADER + 4 * nblocks, 0);
    for b in 0..nblocks {
        let start = BLOSC_HEADER + 4 * b;
        let at = frame.len() as u32;
        frame[start..start + 4].copy_from_slice(&at.to_le_bytes());
        let block = &raw[b * blocksize..((b + 1) * blocksize).min(n)];
        shuffled.clear();
        shuffled.resize(block.len(), 0);
        shuffle(typesize, block, shuffled);
        let packed = lz4_flex::block::compress(shuffled);
        if packed.len() < block.len() {
            frame.extend_from_slice(&(packed.len() as u32).to_le_bytes());
            frame.extend_from_slice(&packed);
        } else {
            // Stored: a stream whose size equals the block size is raw.
            frame.extend_from_slice(&(block.len() as u32).to_le_bytes());
            frame.extend_from_slice(shuffled);
        }
        if frame.len() > n + BLOSC_HEADER {
            return memcpyed(blocksize);
        }
    }
    let ct = frame.len();
    frame[..BLOSC_HEADER].copy_from_slice(&blosc_header(base_flags, typesize as u8, n, blocksize, ct));
    frame
}

fn le32(b: &[u8], at: usize) -> Result<usize, String> {
    b.get(at..at + 4).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize).ok_or_else(|| format!("blosc frame truncated at byte {at}"))
}

/// Decompresses one Blosc 1 frame into exactly `out.len()` bytes. Accepts
/// c-blosc 1.x frames with LZ4 (or zlib) streams, byte shuffle, split or
/// unsplit blocks, and memcpyed frames; bit-shuffled frames are rejected.
pub(super) fn blosc_decompress(frame: &[u8], out: &mut [u8]) -> Result<(), String> {
    if frame.len() < BLOSC_HEADER {
        return Err(format!("blosc frame of {} bytes is shorter than its header", frame.len()));
    }
    let version = frame[0];
    let flags = frame[2];
    let typesize = frame[3] as usize;
    let nbytes = le32(frame, 4)?;
    let blocksize = le32(frame, 8)?;
    let ctbytes = le32(frame, 12)?;
    if nbytes != out.len() {
        return Err(format!("blosc frame holds {nbytes} bytes, expected {}", out.len()));
    }
    if nbytes == 0 {
        return Ok(());
    }
    if version == 0 || version > BLOSC_VERSION_FORMAT {
        return Err(format!("blosc format version {version} is not supported"));
    }
    if flags & BLOSC_FUTURE_FLAG != 0 {
        return Err("blosc frame has unknown flags".into());
    }
    if ctbytes > frame.len() || ctbytes < BLOSC_HEADER {
        return Err(format!("blosc frame claims {ctbytes} bytes, {} present", frame.len()));
    }
    if blocksize == 0 || typesize == 0 {
        return Err("blosc frame has a zero block or type size".into());
    }
    let frame = &frame[..ctbytes];
    if flags & BLOSC_MEMCPYED != 0 {
        if ctbytes != nbytes + BLOSC_HEADER {
            return Err("memcpyed blosc frame has the wrong size".into());
        }
        out.copy_from_slice(&frame[BLOSC_HEADER..]);
        return Ok(());
    }
    let compformat = flags >> 5;
    if compformat != BLOSC_LZ4_FORMAT && compformat != BLOSC_ZLIB_FORMAT {
        return Err(format!("blosc compressor {compformat} is not supported (only LZ4 and zlib)"));
    }
    let blocksize = blocksize.min(nbytes);
    let nblocks = nbytes.div_ceil(blocksize);
    if nblocks > (ctbytes - BLOSC_HEADER) / 4 {
        return Err("blosc frame too short for its block table".into());
    }
    let dont_split = flags & BLOSC_DONT_SPLIT != 0;
    let do_shuffle = flags & BLOSC_DOSHUFFLE != 0 && typesize > 1;
    let mut tmp = vec![0u8; blocksize];
    for b in 0..nblocks {
        let bstart = b * blocksize;
        let bsize = blocksize.min(nbytes - bstart);
        let leftover = bsize < blocksize;
        if flags & BLOSC_DOBITSHUFFLE != 0 && bsize >= typesize {
            return Err("bit-shuffled blosc frames are not supported".into());
        }
        let nsplits = if !dont_split && typesize <= BLOSC_MAX_SPLITS && bsize / typesize >= BLOSC_MIN_BUFFERSIZE && !leftover { typesize } else { 1 };
        let neblock = bsize / nsplits;
        let mut off = le32(frame, BLOSC_HEADER + 4 * b)?;
        let dst: &mut [u8] = if do_shuffle { &mut tmp[..bsize] } else { &mut out[bstart..bstart + bsize] };
        for j in 0..nsplits {
            let cbytes = le32(frame, off)?;
            off += 4;
            let src = frame.get(off..off.saturating_add(cbytes)).ok_or_else(|| format!("blosc stream at byte {off} overruns the frame"))?;
            off += cbytes;
            let d = &mut dst[j * neblock..(j + 1) * neblock];
            if cbytes == neblock {
                d.copy_from_slice(src);
            } else if compformat == BLOSC_LZ4_FORMAT {
                match lz4_flex::block::decompress_into(src, d) {
                    Ok(k) if k == neblock => {}
                    Ok(k) => return Err(format!("LZ4 stream gave {k} bytes, expected {neblock}")),
                    Err(e) => return Err(format!("LZ4: {e}")),
                }
            } else {
                zlib_decompress(src, d)?;
            }
        }
        if nsplits * neblock != bsize {
            return Err("blosc block does not divide into its streams".into());
        }
        if do_shuffle {
            unshuffle(typesize, &tmp[..bsize], &mut out[bstart..bstart + bsize]);
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- half

/// IEEE 754 binary16 bits to f32 (exact).
pub(super) fn half_to_f32(h: u16) -> f32 {
    half::f16::from_bits(h).to_f32()
}

/// f32 to IEEE 754 binary16 bits, rounding to nearest, ties to even (as
/// Imath's `half`, which OpenVDB converts with).
pub(super) fn f32_to_half(f: f32) -> u16 {
    half::f16::from_f32(f).to_bits()
}

/// `f` rounded to half precision and back (`io::truncateRealToHalf`).
#[cfg(test)]
pub(super) fn truncate_to_half(f: f32) -> f32 {
    half_to_f32(f32_to_half(f))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_conversions() {
        for (h, f) in [(0x3c00u16, 1.0f32), (0xc000, -2.0), (0x0001, 5.960_464_5e-8), (0x7bff, 65504.0), (0x0000, 0.0), (0x8000, -0.0)] {
            assert_eq!(half_to_f32(h).to_bits(), f.to_bits(), "{h:#x}");
            assert_eq!(f32_to_half(f), h);
        }
        assert!(half_to_f32(0x7e00).is_nan());
        assert_eq!(half_to_f32(0x7c00), f32::INFINITY);
        for h in 0..=u16::MAX {
            let f = half_to_f32(h);
            if !f.is_nan() {
                assert_eq!(f32_to_half(f), h);
            }
        }
        // Halfway cases go to the even neighbour.
        assert_eq!(truncate_to_half(1.0 + 2f32.powi(-11)), 1.0);
        assert_eq!(truncate_to_half(1.0 + 3.0 * 2f32.powi(-11)), 1.0 + 2f32.powi(-9));
    }

    #[test]
    fn blosc_round_trip() {
        let mut scratch = Vec::new();
        for n in [0usize, 4, 100, 128, 130, 512, 2048, 4096, 131072] {
            let raw: Vec<u8> = (0..n).map(|i| ((i / 7) as u8).wrapping_mul(3)).collect();
            let frame = blosc_compress(&raw, 4, &mut scratch);
            let mut out = vec![0u8; n];
            blosc_decompress(&frame, &mut out).unwrap();
            assert_eq!(out, raw, "n = {n}");
        }
        // Incompressible data becomes a memcpyed frame.
        let mut x = 1u32;
        let raw: Vec<u8> = (0..1000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                x as u8
            })
            .collect();
        let frame = blosc_compress(&raw, 4, &mut scratch);
        assert_eq!(frame.len(), raw.len() + 16);
        let mut out = vec![0u8; raw.len()];
        blosc_decompress(&frame, &mut out).unwrap();
        assert_eq!(out, raw);
    }

    #[test]
    fn mask_compress_cases() {
        let bg = 3.0f32;
        let none = [0u64; 1];
        let mut vals = [bg; 64];
        assert_eq!(mask_compress(&vals, &none, None, bg).meta, NO_MASK_OR_INACTIVE_VALS);
        vals = [-bg; 64];
        assert_eq!(mask_compress(&vals, &none, None, bg).meta, NO_MASK_AND_MINUS_BG);
        vals = [1.0; 64];
        assert_eq!(mask_compress(&vals, &none, None, bg), MaskCompress { meta: NO_MASK_AND_ONE_INACTIVE_VAL, inactive: [1.0, bg] });
        vals[3] = bg;
        vals[0] = -bg;
        vals[1..].fill(bg);
        assert_eq!(mask_compress(&vals, &none, None, bg), MaskCompress { meta: MASK_AND_NO_INACTIVE_VALS, inactive: [-bg, bg] });
        vals[0] = bg;
        vals[5] = -bg;
        assert_eq!(mask_compress(&vals, &none, None, bg), MaskCompress { meta: MASK_AND_NO_INACTIVE_VALS, inactive: [-bg, bg] });
        vals[5] = 7.0;
        assert_eq!(mask_compress(&vals, &none, None, bg), MaskCompress { meta: MASK_AND_ONE_INACTIVE_VAL, inactive: [7.0, bg] });
        vals[0] = 8.0;
        vals[1..].fill(7.0);
        assert_eq!(mask_compress(&vals, &none, None, bg), MaskCompress { meta: MASK_AND_TWO_INACTIVE_VALS, inactive: [8.0, 7.0] });
        vals[9] = bg;
        assert_eq!(mask_compress(&vals, &none, None, bg).meta, NO_MASK_AND_ALL_VALS);
        // Active values and child slots do not count.
        let mut active = [0u64; 1];
        active[0] = 1 | (1 << 9);
        let child = [1u64 << 1];
        vals[1] = 99.0;
        assert_eq!(mask_compress(&vals, &active, Some(&child), bg).meta, NO_MASK_AND_ONE_INACTIVE_VAL);
    }
}
