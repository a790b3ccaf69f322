//! Dense `f32` matrix products for [`crate::nn::Mlp`]: `C = A·B` or `C += A·B`, `C` row-major.
//!
//! Products with a row-major `A` (the forward pass `X·W` and the backward pass's `δ·Wᵀ`) run on
//! the kernels of this module when the CPU has AVX-512F, or else AVX2 and FMA. The weight
//! gradient `Xᵀ·δ` (a transposed `A`, `k` = the batch), and every product on other CPUs, run on
//! matrixmultiply's `sgemm` through `ndarray`'s strided views.
//!
//! **Why not `sgemm` everywhere.** The networks are small: batches of 1–128 rows through layers
//! 28–512 wide. A general GEMM packs both operands on every call, and in a racing run that
//! packing took a quarter of the time (BENCHMARKS.md); a one-row product (acting, one car per
//! policy) was packed into a 16-row tile of which 15 rows were padding. The kernels here broadcast
//! `A` from its rows and read `B`'s rows where they lie, packing `B` only when it is stored
//! transposed (`Wᵀ`), once per call, by register transposes (16 × 16 or 8 × 8). A tile is 8 rows
//! × 32 columns, or 1 row × 128 columns for a single row, with AVX-512F; 6 rows × 16 columns or
//! 1 × 64 with AVX2. One walk over the tiles (`tiles::product`) serves both instruction sets.
//! Per-shape timings are in BENCHMARKS.md; for `Xᵀ·δ` `sgemm` measured faster, so it keeps that
//! product.
//!
//! **Arithmetic.** Every element of a product is a sequential fused multiply-add over `k`,
//! starting from zero, in blocks of [`KC`] = 256; each block's sum is added to `C` with one
//! rounding. That is exactly what matrixmultiply 0.3's AVX-512 and AVX2 + FMA kernels do (`KC` =
//! 256), so on every CPU with FMA the two paths give the same bits (property and grid tests
//! compare them), and every result published before these kernels existed reproduces bit for bit.
//! (On an x86 CPU with AVX but no FMA, matrixmultiply multiplies and adds separately, and results
//! differ in the last bits, as they always did.)
//!
//! **Safety.** This is the one module of the crate with `unsafe`: the intrinsics' loads and
//! stores, behind a run-time check for the instruction set and an assertion that every buffer
//! holds its shape. Lanes past a tile's last column are masked off, so they are neither read nor written.

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView2, ArrayViewMut2};

/// The block of `k` summed before it is added into `C` (matrixmultiply 0.3's `S_KC`).
const KC: usize = 256;

/// Whether a product replaces `C` or is added to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Update {
    /// `C = A·B`.
    Overwrite,
    /// `C += A·B`.
    Accumulate,
}

/// How an operand is stored. For `A` (`m × k`): `RowMajor` is `a[i·k + kk]` and `Transposed` holds
/// `Aᵀ` row-major, `a[kk·m + i]` (as `Xᵀ` in the weight gradient `Xᵀ·δ`). For `B` (`k × n`):
/// `RowMajor` is `b[kk·n + j]` and `Transposed` holds `Bᵀ` row-major, `b[j·k + kk]` (as `Wᵀ` in
/// `δ·Wᵀ`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Layout {
    /// Stored as the matrix itself, row-major.
    RowMajor,
    /// Stored as its transpose, row-major.
    Transposed,
}

/// A product's operands and shape: `A` is `m × k`, `B` is `k × n`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Operands<'a> {
    /// `A`'s values, stored as `a_layout` says.
    pub a: &'a [f32],
    /// How `A` is stored.
    pub a_layout: Layout,
    /// `B`'s values, stored as `b_layout` says.
    pub b: &'a [f32],
    /// How `B` is stored.
    pub b_layout: Layout,
    /// Rows of `A` and `C`.
    pub m: usize,
    /// Columns of `A`, rows of `B`.
    pub k: usize,
    /// Columns of `B` and `C`.
    pub n: usize,
}

/// `C = A·B` or `C += A·B` into the row-major `m × n` matrix at the start of `c` (values past
/// `m·n` are left alone). `scratch` receives the packed block of a transposed `B` (at most
/// `256 · n` values, rounded up to whole tiles); once it has grown, the call allocates nothing.
///
/// # Panics
/// If a buffer is shorter than its shape, or a shape overflows `usize` (programming errors inside
/// the crate).
#[allow(unsafe_code)]
pub(crate) fn matmul(ops: Operands<'_>, c: &mut [f32], update: Update, scratch: &mut Vec<f32>) {
    let Operands { a, b, m, k, n, .. } = ops;
    let holds =
        |len: usize, rows: usize, cols: usize| rows.checked_mul(cols).is_some_and(|v| v <= len);
    assert!(
        holds(a.len(), m, k) && holds(b.len(), k, n) && holds(c.len(), m, n),
        "matmul: buffers shorter than {m}×{k} · {k}×{n}"
    );
    // The weight gradient `Xᵀ·δ` (A transposed, k = the batch) measured faster on sgemm.
    #[cfg(target_arch = "x86_64")]
    if ops.a_layout == Layout::RowMajor {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above), and `a`, `b` and `c` hold at
            // least the values the shape needs (asserted above), which is all
            // `avx512::product` reads and writes.
            unsafe { avx512::product(ops, c, update, scratch) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: as above, with AVX2 and FMA for `avx2::product`.
            unsafe { avx2::product(ops, c, update, scratch) };
            return;
        }
    }
    let _ = scratch;
    sgemm(ops, c, update);
}

/// The product on matrixmultiply's `sgemm`: every product on CPUs without AVX-512F or AVX2 + FMA,
/// and `Xᵀ·δ` (a transposed `A`) on all.
fn sgemm(ops: Operands<'_>, c: &mut [f32], update: Update) {
    let Operands {
        a,
        a_layout,
        b,
        b_layout,
        m,
        k,
        n,
    } = ops;
    let a = view(a, m, k, a_layout).expect("A holds m·k values");
    let b = view(b, k, n, b_layout).expect("B holds k·n values");
    let mut c = ArrayViewMut2::from_shape((m, n), &mut c[..m * n]).expect("C holds m·n values");
    let beta = match update {
        Update::Overwrite => 0.0,
        Update::Accumulate => 1.0,
    };
    general_mat_mul(1.0, &a, &b, beta, &mut c);
}

/// The `rows × cols` matrix stored at the start of `data` as `layout` says.
fn view(
    data: &[f32],
    rows: usize,
    cols: usize,
    layout: Layout,
) -> Result<ArrayView2<'_, f32>, ndarray::ShapeError> {
    match layout {
        Layout::RowMajor => ArrayView2::from_shape((rows, cols), &data[..rows * cols]),
        Layout::Transposed => {
            ArrayView2::from_shape((cols, rows), &data[..rows * cols]).map(|v| v.reversed_axes())
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod tiles {
    //! What the AVX-512F and AVX2 kernels share: the walk over blocks of `k` and tiles of `C`,
    //! and the tile's description. A tile of `R` rows × `V` vectors keeps its sums in `R·V`
    //! registers; each step of `kk` loads `V` vectors of `B`, broadcasts `R` values of `A` and
    //! issues `R·V` fused multiply-adds. Columns past `n` are masked off in loads and stores.

    use super::{KC, Layout, Operands, Update};

    /// One instruction set's tile kernel and packing of a transposed `B`.
    pub(super) trait Kernel {
        /// Lanes of a vector.
        const LANES: usize;
        /// Rows of a tile.
        const ROWS: usize;
        /// Vectors across a tile of several rows.
        const VECTORS: usize;
        /// Vectors across a single row's tile: enough independent sums to hide the FMA latency.
        const ROW_VECTORS: usize;

        /// Packs rows `k0..k0 + kc` (`block`) of `B` from its transpose `b` (`n × k`, row-major;
        /// `shape` is `(k, n)`) into `scratch` as tiles `width` columns wide, each tile's rows
        /// contiguous and the last tile zero-padded.
        ///
        /// # Safety
        /// The instruction set is the CPU's, `b` holds `n·k` values, `k0 + kc ≤ k`, and `width`
        /// is a multiple of [`Kernel::LANES`].
        unsafe fn pack_transposed(
            b: &[f32],
            shape: (usize, usize),
            block: (usize, usize),
            width: usize,
            scratch: &mut Vec<f32>,
        );

        /// Sums the tile of `rows` rows (1 × [`Kernel::ROW_VECTORS`] vectors when `single_row`,
        /// else `rows` ≤ [`Kernel::ROWS`] × [`Kernel::VECTORS`]) and writes or adds it into C.
        ///
        /// # Safety
        /// The instruction set is the CPU's; `rows` ≤ [`Kernel::ROWS`] and `block.columns` ≤ the
        /// tile's width; the block's rows of A and C, and its `kc` rows of B (in place or
        /// packed), lie inside their buffers.
        unsafe fn run(block: &Block, single_row: bool, rows: usize);
    }

    /// One tile of `C` and the slices of `A` and `B` it sums over.
    pub(super) struct Block {
        /// Element (first row, first kk) of A (row-major).
        pub a: *const f32,
        /// Step between rows of A.
        pub a_row: usize,
        /// Steps of kk.
        pub kc: usize,
        /// First column of the tile in row kk = 0 of B.
        pub b: *const f32,
        /// Step between rows of B.
        pub b_step: usize,
        /// Element (first row, first column) of the tile in C.
        pub c: *mut f32,
        /// Row length of C.
        pub n: usize,
        /// Columns of the tile inside C (the rest are masked off).
        pub columns: usize,
        /// Whether the tile replaces C or is added to it.
        pub update: Update,
    }

    /// See [`super::matmul`]; `A` must be row-major.
    ///
    /// # Safety
    /// `K`'s instruction set must be the CPU's, and `ops.a`, `ops.b` and `c` must hold the values
    /// of their shapes (`m·k`, `k·n`, `m·n`).
    #[inline(always)]
    pub(super) unsafe fn product<K: Kernel>(
        ops: Operands<'_>,
        c: &mut [f32],
        update: Update,
        scratch: &mut Vec<f32>,
    ) {
        let Operands {
            a,
            a_layout,
            b,
            b_layout,
            m,
            k,
            n,
        } = ops;
        debug_assert_eq!(a_layout, Layout::RowMajor);
        if k == 0 || m == 0 || n == 0 {
            if update == Update::Overwrite {
                c[..m * n].fill(0.0);
            }
            return;
        }
        let width = if m == 1 { K::ROW_VECTORS } else { K::VECTORS } * K::LANES;
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            let update = if k0 == 0 { update } else { Update::Accumulate };
            // B is read where it lies, unless it is stored transposed: then its rows are
            // scattered, and block k0 of it is packed once for all the row blocks to share.
            let (b_ptr, b_step, tile_step) = match b_layout {
                Layout::RowMajor => {
                    // SAFETY: row k0 of B exists (k0 < k).
                    (unsafe { b.as_ptr().add(k0 * n) }, n, width)
                }
                Layout::Transposed => {
                    // SAFETY: the instruction set is the CPU's (the caller's promise); `b`
                    // holds `Bᵀ`.
                    unsafe { K::pack_transposed(b, (k, n), (k0, kc), width, scratch) };
                    (scratch.as_ptr(), width, kc * width)
                }
            };
            for i0 in (0..m).step_by(K::ROWS) {
                let rows = K::ROWS.min(m - i0);
                for (t, j0) in (0..n).step_by(width).enumerate() {
                    let block = Block {
                        // SAFETY: element (i0, k0) of A exists.
                        a: unsafe { a.as_ptr().add(i0 * k + k0) },
                        a_row: k,
                        kc,
                        // SAFETY: tile t's first column in row k0 of the (packed or in-place) B.
                        b: unsafe { b_ptr.add(t * tile_step) },
                        b_step,
                        // SAFETY: element (i0, j0) of C exists.
                        c: unsafe { c.as_mut_ptr().add(i0 * n + j0) },
                        n,
                        columns: (n - j0).min(width),
                        update,
                    };
                    // SAFETY: the block's rows, steps of k and columns lie inside A, C and B
                    // (or its packed block in `scratch`); `rows` ≤ ROWS, columns ≤ width.
                    unsafe { K::run(&block, m == 1, rows) };
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    //! The AVX-512F kernels: tiles of 8 rows × 32 columns or 1 row × 128, `Wᵀ` packed by 16 × 16
    //! register transposes.

    use super::tiles::{self, Block, Kernel};
    use super::{Operands, Update};
    use std::arch::x86_64::*;

    /// Lanes of a vector.
    const LANES: usize = 16;
    /// Vectors across a tile of several rows.
    const VECTORS: usize = 2;
    /// Vectors across a single row's tile.
    const ROW_VECTORS: usize = 8;

    /// The AVX-512F instruction set.
    struct Avx512;

    /// See [`super::matmul`]; `A` must be row-major.
    ///
    /// # Safety
    /// The CPU must have AVX-512F, and `ops.a`, `ops.b` and `c` must hold the values of their
    /// shapes (`m·k`, `k·n`, `m·n`).
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn product(
        ops: Operands<'_>,
        c: &mut [f32],
        update: Update,
        scratch: &mut Vec<f32>,
    ) {
        // SAFETY: the caller's promises are `tiles::product`'s.
        unsafe { tiles::product::<Avx512>(ops, c, update, scratch) }
    }

    impl Kernel for Avx512 {
        const LANES: usize = LANES;
        const ROWS: usize = 8;
        const VECTORS: usize = VECTORS;
        const ROW_VECTORS: usize = ROW_VECTORS;

        /// 16 rows of `b` × 16 values of `kk` at a time are loaded as vectors (masked past `kc`;
        /// rows past `n` are not loaded and stay zero), transposed in registers and stored as 16
        /// tile rows. The 64 × 128 × 128 `δ·Wᵀ` took 31 µs this way against 42 µs with gathers
        /// (BENCHMARKS.md).
        #[inline(always)]
        unsafe fn pack_transposed(
            b: &[f32],
            (k, n): (usize, usize),
            (k0, kc): (usize, usize),
            width: usize,
            scratch: &mut Vec<f32>,
        ) {
            let tiles = n.div_ceil(width);
            if scratch.len() < tiles * kc * width {
                scratch.resize(tiles * kc * width, 0.0);
            }
            for (t, tile) in scratch.chunks_exact_mut(kc * width).take(tiles).enumerate() {
                for v in 0..width / LANES {
                    let first = t * width + v * LANES;
                    let rows = n.saturating_sub(first).min(LANES);
                    for kk0 in (0..kc).step_by(LANES) {
                        let steps = (kc - kk0).min(LANES);
                        let mask = ((1u32 << steps) - 1) as u16;
                        // SAFETY: AVX-512F (the caller's promise, which `transpose16` needs
                        // too); rows first + r < n of b, values k0 + kk0 .. + steps ≤ k (masked);
                        // the stores go to tile rows kk0 .. + steps ≤ kc, lanes v·16 .. + 16 ≤
                        // width. Rows past n stay zero: the padding.
                        unsafe {
                            let mut block = [_mm512_setzero_ps(); LANES];
                            for (r, row) in block.iter_mut().enumerate().take(rows) {
                                let src = b.as_ptr().add((first + r) * k + k0 + kk0);
                                *row = _mm512_maskz_loadu_ps(mask, src);
                            }
                            let columns = transpose16(block);
                            for (s, column) in columns.iter().enumerate().take(steps) {
                                let dst = tile.as_mut_ptr().add((kk0 + s) * width + v * LANES);
                                _mm512_storeu_ps(dst, *column);
                            }
                        }
                    }
                }
            }
        }

        #[inline(always)]
        unsafe fn run(block: &Block, single_row: bool, rows: usize) {
            // SAFETY: the caller's promises.
            unsafe {
                match (single_row, rows) {
                    (true, _) => run::<1, ROW_VECTORS>(block),
                    (_, 8) => run::<8, VECTORS>(block),
                    (_, 7) => run::<7, VECTORS>(block),
                    (_, 6) => run::<6, VECTORS>(block),
                    (_, 5) => run::<5, VECTORS>(block),
                    (_, 4) => run::<4, VECTORS>(block),
                    (_, 3) => run::<3, VECTORS>(block),
                    (_, 2) => run::<2, VECTORS>(block),
                    _ => run::<1, VECTORS>(block),
                }
            }
        }
    }

    /// The transpose of a 16 × 16 block held as 16 row vectors: element `r` of output `c` is
    /// element `c` of input `r`.
    ///
    /// # Safety
    /// The CPU must have AVX-512F.
    #[inline(always)]
    unsafe fn transpose16(rows: [__m512; LANES]) -> [__m512; LANES] {
        // SAFETY: value intrinsics only, on a CPU with AVX-512F (the caller's promise).
        unsafe {
            let r = rows;
            let mut t = [_mm512_setzero_ps(); LANES];
            for i in 0..8 {
                t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
                t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
            }
            let mut u = [_mm512_setzero_ps(); LANES];
            for g in 0..4 {
                let (a, b, c, d) = (t[4 * g], t[4 * g + 1], t[4 * g + 2], t[4 * g + 3]);
                u[4 * g] = _mm512_shuffle_ps::<0x44>(a, c);
                u[4 * g + 1] = _mm512_shuffle_ps::<0xEE>(a, c);
                u[4 * g + 2] = _mm512_shuffle_ps::<0x44>(b, d);
                u[4 * g + 3] = _mm512_shuffle_ps::<0xEE>(b, d);
            }
            let mut w = [_mm512_setzero_ps(); LANES];
            for h in 0..2 {
                for i in 0..4 {
                    let (a, b) = (u[8 * h + i], u[8 * h + 4 + i]);
                    w[8 * h + i] = _mm512_shuffle_f32x4::<0x88>(a, b);
                    w[8 * h + 4 + i] = _mm512_shuffle_f32x4::<0xDD>(a, b);
                }
            }
            let mut out = [_mm512_setzero_ps(); LANES];
            for i in 0..8 {
                out[i] = _mm512_shuffle_f32x4::<0x88>(w[i], w[8 + i]);
                out[8 + i] = _mm512_shuffle_f32x4::<0xDD>(w[i], w[8 + i]);
            }
            out
        }
    }

    #[cfg(test)]
    #[test]
    fn transpose16_transposes() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("no AVX-512F on this CPU: transpose16 is not run");
            return;
        }
        let values: Vec<f32> = (0..256).map(|i| i as f32).collect();
        // SAFETY: AVX-512F checked above; loads and stores of 16 values inside 256.
        unsafe {
            let mut rows = [_mm512_setzero_ps(); LANES];
            for (r, row) in rows.iter_mut().enumerate() {
                *row = _mm512_loadu_ps(values.as_ptr().add(16 * r));
            }
            let columns = transpose16(rows);
            let mut out = [0.0f32; 256];
            for (c, column) in columns.iter().enumerate() {
                _mm512_storeu_ps(out.as_mut_ptr().add(16 * c), *column);
            }
            for r in 0..16 {
                for c in 0..16 {
                    assert_eq!(out[16 * c + r], values[16 * r + c], "row {r} column {c}");
                }
            }
        }
    }

    /// Sums the `R`-row tile of `V` vectors and writes or adds it into C.
    ///
    /// # Safety
    /// AVX-512F; `R` rows of A from `a` (steps `a_row`) with `kc` values each, `kc` rows of B
    /// from `b` (step `b_step`) with `columns` values each, and `R` rows of C from `c` (step `n`)
    /// with `columns` values each, all in bounds.
    #[inline(always)]
    unsafe fn run<const R: usize, const V: usize>(block: &Block) {
        debug_assert!(block.columns <= V * LANES);
        let mut masks = [0u16; V];
        for (v, mask) in masks.iter_mut().enumerate() {
            let lanes = block.columns.saturating_sub(v * LANES).min(LANES);
            *mask = ((1u32 << lanes) - 1) as u16;
        }
        // SAFETY: the loads and stores stay within the rows and columns the caller vouches for
        // (masked-off lanes are neither read nor written), on a CPU with AVX-512F.
        unsafe {
            let mut sums = [[_mm512_setzero_ps(); V]; R];
            for kk in 0..block.kc {
                let b_row = block.b.add(kk * block.b_step);
                let mut bv = [_mm512_setzero_ps(); V];
                for v in 0..V {
                    // `wrapping_add`: a vector wholly past the last column has mask 0 and a
                    // pointer that may lie past the allocation; it is never dereferenced.
                    bv[v] = _mm512_maskz_loadu_ps(masks[v], b_row.wrapping_add(v * LANES));
                }
                let a_col = block.a.add(kk);
                for r in 0..R {
                    let x = _mm512_set1_ps(*a_col.add(r * block.a_row));
                    for v in 0..V {
                        sums[r][v] = _mm512_fmadd_ps(x, bv[v], sums[r][v]);
                    }
                }
            }
            for (r, row) in sums.iter().enumerate() {
                for v in 0..V {
                    let out = block.c.wrapping_add(r * block.n + v * LANES);
                    let value = match block.update {
                        Update::Overwrite => row[v],
                        Update::Accumulate => {
                            _mm512_add_ps(_mm512_maskz_loadu_ps(masks[v], out), row[v])
                        }
                    };
                    _mm512_mask_storeu_ps(out, masks[v], value);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    //! The AVX2 + FMA kernels: tiles of 6 rows × 16 columns (12 sums, 2 vectors of `B` and a
    //! broadcast in the 16 registers) or 1 row × 64, `Wᵀ` packed by 8 × 8 register transposes.

    use super::tiles::{self, Block, Kernel};
    use super::{Operands, Update};
    use std::arch::x86_64::*;

    /// Lanes of a vector.
    const LANES: usize = 8;
    /// Vectors across a tile of several rows.
    const VECTORS: usize = 2;
    /// Vectors across a single row's tile.
    const ROW_VECTORS: usize = 8;

    /// The AVX2 + FMA instruction sets.
    struct Avx2;

    /// See [`super::matmul`]; `A` must be row-major.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA, and `ops.a`, `ops.b` and `c` must hold the values of their
    /// shapes (`m·k`, `k·n`, `m·n`).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn product(
        ops: Operands<'_>,
        c: &mut [f32],
        update: Update,
        scratch: &mut Vec<f32>,
    ) {
        // SAFETY: the caller's promises are `tiles::product`'s.
        unsafe { tiles::product::<Avx2>(ops, c, update, scratch) }
    }

    /// The mask of the first `lanes` (≤ 8) lanes, for `maskload` and `maskstore`.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[inline(always)]
    unsafe fn first_lanes(lanes: usize) -> __m256i {
        // SAFETY: value intrinsics only, on a CPU with AVX2 (the caller's promise).
        unsafe {
            let index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes as i32), index)
        }
    }

    impl Kernel for Avx2 {
        const LANES: usize = LANES;
        const ROWS: usize = 6;
        const VECTORS: usize = VECTORS;
        const ROW_VECTORS: usize = ROW_VECTORS;

        /// 8 rows of `b` × 8 values of `kk` at a time are loaded as vectors (masked past `kc`;
        /// rows past `n` are not loaded and stay zero), transposed in registers and stored as 8
        /// tile rows.
        #[inline(always)]
        unsafe fn pack_transposed(
            b: &[f32],
            (k, n): (usize, usize),
            (k0, kc): (usize, usize),
            width: usize,
            scratch: &mut Vec<f32>,
        ) {
            let tiles = n.div_ceil(width);
            if scratch.len() < tiles * kc * width {
                scratch.resize(tiles * kc * width, 0.0);
            }
            for (t, tile) in scratch.chunks_exact_mut(kc * width).take(tiles).enumerate() {
                for v in 0..width / LANES {
                    let first = t * width + v * LANES;
                    let rows = n.saturating_sub(first).min(LANES);
                    for kk0 in (0..kc).step_by(LANES) {
                        let steps = (kc - kk0).min(LANES);
                        // SAFETY: AVX2 (the caller's promise, which `first_lanes` and
                        // `transpose8` need too); rows first + r < n of b, values k0 + kk0 ..
                        // + steps ≤ k (masked); the stores go to tile rows kk0 .. + steps ≤ kc,
                        // lanes v·8 .. + 8 ≤ width. Rows past n stay zero: the padding.
                        unsafe {
                            let mask = first_lanes(steps);
                            let mut block = [_mm256_setzero_ps(); LANES];
                            for (r, row) in block.iter_mut().enumerate().take(rows) {
                                let src = b.as_ptr().add((first + r) * k + k0 + kk0);
                                *row = _mm256_maskload_ps(src, mask);
                            }
                            let columns = transpose8(block);
                            for (s, column) in columns.iter().enumerate().take(steps) {
                                let dst = tile.as_mut_ptr().add((kk0 + s) * width + v * LANES);
                                _mm256_storeu_ps(dst, *column);
                            }
                        }
                    }
                }
            }
        }

        #[inline(always)]
        unsafe fn run(block: &Block, single_row: bool, rows: usize) {
            // A masked load is several times slower than a plain one on some CPUs (AMD's
            // `vmaskmovps`), so only a partial tile is masked, and a tile of at most 8 columns
            // (a policy head) is one vector wide.
            // SAFETY: the caller's promises.
            unsafe {
                match (single_row, block.columns <= LANES, rows) {
                    (true, false, _) => rows_of::<1, ROW_VECTORS>(block),
                    (_, true, 6) => rows_of::<6, 1>(block),
                    (_, true, 5) => rows_of::<5, 1>(block),
                    (_, true, 4) => rows_of::<4, 1>(block),
                    (_, true, 3) => rows_of::<3, 1>(block),
                    (_, true, 2) => rows_of::<2, 1>(block),
                    (_, true, _) => rows_of::<1, 1>(block),
                    (_, _, 6) => rows_of::<6, VECTORS>(block),
                    (_, _, 5) => rows_of::<5, VECTORS>(block),
                    (_, _, 4) => rows_of::<4, VECTORS>(block),
                    (_, _, 3) => rows_of::<3, VECTORS>(block),
                    (_, _, 2) => rows_of::<2, VECTORS>(block),
                    _ => rows_of::<1, VECTORS>(block),
                }
            }
        }
    }

    /// [`run`] for a tile of `R` rows × `V` vectors, plain if it is whole.
    ///
    /// # Safety
    /// As [`run`]'s.
    #[inline(always)]
    unsafe fn rows_of<const R: usize, const V: usize>(block: &Block) {
        // SAFETY: the caller's promises.
        unsafe {
            if block.columns == V * LANES {
                run::<R, V, true>(block)
            } else {
                run::<R, V, false>(block)
            }
        }
    }

    /// The transpose of an 8 × 8 block held as 8 row vectors: element `r` of output `c` is
    /// element `c` of input `r`.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[inline(always)]
    unsafe fn transpose8(r: [__m256; LANES]) -> [__m256; LANES] {
        // SAFETY: value intrinsics only, on a CPU with AVX2 (the caller's promise).
        unsafe {
            let mut t = [_mm256_setzero_ps(); LANES];
            for i in 0..4 {
                t[2 * i] = _mm256_unpacklo_ps(r[2 * i], r[2 * i + 1]);
                t[2 * i + 1] = _mm256_unpackhi_ps(r[2 * i], r[2 * i + 1]);
            }
            let mut u = [_mm256_setzero_ps(); LANES];
            for g in 0..2 {
                let (a, b, c, d) = (t[4 * g], t[4 * g + 1], t[4 * g + 2], t[4 * g + 3]);
                u[4 * g] = _mm256_shuffle_ps::<0x44>(a, c);
                u[4 * g + 1] = _mm256_shuffle_ps::<0xEE>(a, c);
                u[4 * g + 2] = _mm256_shuffle_ps::<0x44>(b, d);
                u[4 * g + 3] = _mm256_shuffle_ps::<0xEE>(b, d);
            }
            let mut out = [_mm256_setzero_ps(); LANES];
            for i in 0..4 {
                out[i] = _mm256_permute2f128_ps::<0x20>(u[i], u[4 + i]);
                out[4 + i] = _mm256_permute2f128_ps::<0x31>(u[i], u[4 + i]);
            }
            out
        }
    }

    #[cfg(test)]
    #[test]
    fn transpose8_transposes() {
        if !(std::arch::is_x86_feature_detected!("avx2")) {
            eprintln!("no AVX2 on this CPU: transpose8 is not run");
            return;
        }
        let values: Vec<f32> = (0..64).map(|i| i as f32).collect();
        // SAFETY: AVX2 checked above; loads and stores of 8 values inside 64.
        unsafe {
            let mut rows = [_mm256_setzero_ps(); LANES];
            for (r, row) in rows.iter_mut().enumerate() {
                *row = _mm256_loadu_ps(values.as_ptr().add(8 * r));
            }
            let columns = transpose8(rows);
            let mut out = [0.0f32; 64];
            for (c, column) in columns.iter().enumerate() {
                _mm256_storeu_ps(out.as_mut_ptr().add(8 * c), *column);
            }
            for r in 0..8 {
                for c in 0..8 {
                    assert_eq!(out[8 * c + r], values[8 * r + c], "row {r} column {c}");
                }
            }
        }
    }

    /// Sums the `R`-row tile of `V` vectors and writes or adds it into C, with plain loads and
    /// stores if `FULL` (the tile is `V` whole vectors wide), else masked ones.
    ///
    /// # Safety
    /// AVX2 and FMA; `R` rows of A from `a` (steps `a_row`) with `kc` values each, `kc` rows of B
    /// from `b` (step `b_step`) with `columns` values each, and `R` rows of C from `c` (step `n`)
    /// with `columns` values each, all in bounds.
    #[inline(always)]
    unsafe fn run<const R: usize, const V: usize, const FULL: bool>(block: &Block) {
        debug_assert!(block.columns <= V * LANES);
        debug_assert!(!FULL || block.columns == V * LANES);
        // SAFETY: the loads and stores stay within the rows and columns the caller vouches for
        // (masked-off lanes are neither read nor written), on a CPU with AVX2 and FMA.
        unsafe {
            let mut masks = [_mm256_setzero_si256(); V];
            for (v, mask) in masks.iter_mut().enumerate() {
                *mask = first_lanes(block.columns.saturating_sub(v * LANES).min(LANES));
            }
            let mut sums = [[_mm256_setzero_ps(); V]; R];
            for kk in 0..block.kc {
                let b_row = block.b.add(kk * block.b_step);
                let mut bv = [_mm256_setzero_ps(); V];
                for v in 0..V {
                    // `wrapping_add`: a vector wholly past the last column has an empty mask
                    // and a pointer that may lie past the allocation; it is never dereferenced.
                    let src = b_row.wrapping_add(v * LANES);
                    bv[v] = if FULL {
                        _mm256_loadu_ps(src)
                    } else {
                        _mm256_maskload_ps(src, masks[v])
                    };
                }
                let a_col = block.a.add(kk);
                for r in 0..R {
                    let x = _mm256_set1_ps(*a_col.add(r * block.a_row));
                    for v in 0..V {
                        sums[r][v] = _mm256_fmadd_ps(x, bv[v], sums[r][v]);
                    }
                }
            }
            for (r, row) in sums.iter().enumerate() {
                for v in 0..V {
                    let out = block.c.wrapping_add(r * block.n + v * LANES);
                    let value = match (block.update, FULL) {
                        (Update::Overwrite, _) => row[v],
                        (Update::Accumulate, true) => _mm256_add_ps(_mm256_loadu_ps(out), row[v]),
                        (Update::Accumulate, false) => {
                            _mm256_add_ps(_mm256_maskload_ps(out, masks[v]), row[v])
                        }
                    };
                    if FULL {
                        _mm256_storeu_ps(out, value);
                    } else {
                        _mm256_maskstore_ps(out, masks[v], value);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A product as [`matmul`] computes it.
    type Product = fn(Operands<'_>, &mut [f32], Update, &mut Vec<f32>);

    /// `matmul` itself, and each kernel this CPU can run called directly (so that the AVX2
    /// kernels are checked on CPUs that would dispatch to AVX-512F), for a row-major `A`.
    #[allow(unsafe_code)]
    fn products(a_layout: Layout) -> Vec<(&'static str, Product)> {
        let mut all: Vec<(&'static str, Product)> = vec![("matmul", matmul)];
        #[cfg(target_arch = "x86_64")]
        if a_layout == Layout::RowMajor {
            if std::arch::is_x86_feature_detected!("avx512f") {
                all.push(("avx512", |ops, c, update, scratch| {
                    assert_fits(ops, c);
                    // SAFETY: AVX-512F is checked above, the shapes just now.
                    unsafe { avx512::product(ops, c, update, scratch) }
                }));
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                all.push(("avx2", |ops, c, update, scratch| {
                    assert_fits(ops, c);
                    // SAFETY: AVX2 and FMA are checked above, the shapes just now.
                    unsafe { avx2::product(ops, c, update, scratch) }
                }));
            }
        }
        let _ = a_layout;
        all
    }

    /// Panics unless A, B and C hold their shapes and A is row-major, as the kernels need.
    fn assert_fits(ops: Operands<'_>, c: &[f32]) {
        let Operands { a, b, m, k, n, .. } = ops;
        let holds = |len: usize, rows: usize, cols: usize| {
            rows.checked_mul(cols).is_some_and(|values| values <= len)
        };
        assert!(ops.a_layout == Layout::RowMajor);
        assert!(holds(a.len(), m, k) && holds(b.len(), k, n) && holds(c.len(), m, n));
    }

    fn values(len: usize, seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..len).map(|_| rng.random_range(-2.0..2.0)).collect()
    }

    /// Compares `matmul` with matrixmultiply's `sgemm` bit for bit, with a sentinel tail after C
    /// that must survive, and the caller's `scratch` (reused across calls, as `Mlp` does).
    fn check(
        shape: (usize, usize, usize),
        layouts: (Layout, Layout),
        update: Update,
        seed: u64,
        scratch: &mut Vec<f32>,
    ) {
        let (m, k, n) = shape;
        let a = values(m * k, seed);
        let b = values(k * n, seed ^ 0xb);
        let ops = Operands {
            a: &a,
            a_layout: layouts.0,
            b: &b,
            b_layout: layouts.1,
            m,
            k,
            n,
        };
        const TAIL: usize = 40;
        let start = values(m * n, seed ^ 0xc);
        let mut theirs = start.clone();
        sgemm(ops, &mut theirs, update);
        for (name, product) in products(layouts.0) {
            let mut ours = start.clone();
            ours.extend([f32::NAN; TAIL]);
            product(ops, &mut ours, update, scratch);
            for (i, (x, y)) in ours.iter().zip(&theirs).enumerate() {
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "{name}: {m}×{k}·{k}×{n} {layouts:?} {update:?}, element {i}: {x} against \
                     sgemm's {y}"
                );
            }
            assert!(
                ours[m * n..].iter().all(|v| v.is_nan()),
                "{name}: {m}×{k}·{k}×{n}: values past C were written"
            );
        }
    }

    fn layout(transposed: bool) -> Layout {
        if transposed {
            Layout::Transposed
        } else {
            Layout::RowMajor
        }
    }

    fn update(accumulate: bool) -> Update {
        if accumulate {
            Update::Accumulate
        } else {
            Update::Overwrite
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        /// Any shape (rows not a multiple of 8, columns not of 16, `k` across the 256 block, a
        /// single row a quarter of the time), `B` layout and update gives matrixmultiply's
        /// result bit for bit. (A transposed `A` always goes to `sgemm`; the network-shape test checks it is routed there.)
        #[test]
        fn products_match_matrixmultiply_bit_for_bit(
            m in prop_oneof![Just(1usize), 1usize..40],
            k in 1usize..600,
            n in 1usize..300,
            b_transposed in any::<bool>(),
            accumulate in any::<bool>(),
            seed in any::<u64>(),
        ) {
            let layouts = (Layout::RowMajor, layout(b_transposed));
            check((m, k, n), layouts, update(accumulate), seed, &mut Vec::new());
        }
    }

    /// The tile edges of both kernels (rows 1, 5–9, 12, 13, 17; columns around 8, 16, 32, 64
    /// and 128; `k` around 8, 16 and 256), one scratch reused from large products to small.
    #[test]
    fn tile_edges_match_matrixmultiply_bit_for_bit() {
        if products(Layout::RowMajor).len() == 1 {
            eprintln!(
                "no AVX-512F nor AVX2 + FMA on this CPU: both sides of the comparison are sgemm"
            );
        }
        let mut scratch = Vec::new();
        let mut seed = 0;
        for k in [513, 257, 256, 255, 17, 16, 9, 8, 7, 1] {
            for n in [
                257, 129, 128, 127, 65, 64, 63, 33, 31, 17, 16, 15, 9, 8, 7, 1,
            ] {
                for m in [17, 13, 12, 9, 8, 7, 6, 5, 2, 1] {
                    for b_t in [false, true] {
                        for accumulate in [false, true] {
                            seed += 1;
                            let layouts = (Layout::RowMajor, layout(b_t));
                            check((m, k, n), layouts, update(accumulate), seed, &mut scratch);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_network_shapes_match_matrixmultiply_bit_for_bit() {
        // Acting (one row), minibatches, weight gradients (k = batch), heads of a few columns,
        // the discriminator's and the curiosity module's 256- and 512-wide layers.
        let shapes = [
            (1, 28, 128),
            (1, 128, 128),
            (1, 128, 6),
            (8, 128, 128),
            (64, 128, 128),
            (128, 64, 128),
            (64, 128, 6),
            (64, 512, 256),
            (262, 64, 256),
            (2048, 256, 256),
        ];
        let mut scratch = Vec::new();
        for (i, &shape) in shapes.iter().enumerate() {
            for a_t in [false, true] {
                for b_t in [false, true] {
                    for accumulate in [false, true] {
                        let layouts = (layout(a_t), layout(b_t));
                        check(shape, layouts, update(accumulate), i as u64, &mut scratch);
                    }
                }
            }
        }
    }

    #[test]
    fn empty_shapes_give_zero_or_leave_c() {
        for (m, k, n) in [(2, 0, 3), (0, 4, 3), (2, 4, 0)] {
            let (a, b) = (vec![1.0; m * k], vec![1.0; k * n]);
            let ops = Operands {
                a: &a,
                a_layout: Layout::RowMajor,
                b: &b,
                b_layout: Layout::RowMajor,
                m,
                k,
                n,
            };
            let mut c = vec![3.0; m * n + 2];
            matmul(ops, &mut c, Update::Accumulate, &mut Vec::new());
            assert_eq!(c, vec![3.0; m * n + 2]);
            matmul(ops, &mut c, Update::Overwrite, &mut Vec::new());
            let mut expected = vec![0.0; m * n];
            expected.extend([3.0, 3.0]);
            assert_eq!(c, expected, "{m}×{k}·{k}×{n}");
        }
    }
}

/// Per-shape timings of the kernels against `sgemm`, for BENCHMARKS.md:
/// `cargo test -p av-ppo --release --lib gemm::timing -- --ignored --nocapture`.
/// It asserts nothing (times are not test outcomes); the shapes are a racing run's.
#[cfg(test)]
mod timing {
    use super::*;

    #[test]
    #[ignore = "a measurement, not a check: run it with --ignored --nocapture"]
    fn per_shape_timings_against_sgemm() {
        // (m, k, n, A transposed, B transposed): acting (one row, a hidden layer and the head),
        // forward passes, δ·Wᵀ, Xᵀ·δ.
        let shapes = [
            (1, 128, 128, false, false),
            (1, 128, 6, false, false),
            (8, 128, 128, false, false),
            (64, 128, 128, false, false),
            (64, 128, 6, false, false),
            (64, 256, 256, false, false),
            (64, 512, 256, false, false),
            (128, 256, 256, false, false),
            (64, 128, 128, false, true),
            (64, 256, 512, false, true),
            (128, 64, 128, true, false),
        ];
        println!("| m × k × n | A, B stored | kernels, µs | sgemm, µs | speed-up |");
        println!("|---|---|---|---|---|");
        for (m, k, n, a_t, b_t) in shapes {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 7919) % 1000) as f32 / 1e3 - 0.5)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 104_729) % 1000) as f32 / 1e3 - 0.5)
                .collect();
            let layout = |t| {
                if t {
                    Layout::Transposed
                } else {
                    Layout::RowMajor
                }
            };
            let ops = Operands {
                a: &a,
                a_layout: layout(a_t),
                b: &b,
                b_layout: layout(b_t),
                m,
                k,
                n,
            };
            let mut c = vec![0.0f32; m * n];
            let mut scratch = Vec::new();
            let reps = (2_000_000 / (m * k * n)).max(5);
            // The best of 7 trials of `reps` products each, to see past a shared machine.
            let mut best = [f64::MAX; 2];
            for _ in 0..7 {
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    matmul(ops, &mut c, Update::Overwrite, &mut scratch);
                }
                best[0] = best[0].min(t.elapsed().as_secs_f64() / reps as f64 * 1e6);
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    sgemm(ops, &mut c, Update::Overwrite);
                }
                best[1] = best[1].min(t.elapsed().as_secs_f64() / reps as f64 * 1e6);
            }
            let stored = |t| if t { "transposed" } else { "row-major" };
            println!(
                "| {m} × {k} × {n} | {}, {} | {:.1} | {:.1} | {:.2}× |",
                stored(a_t),
                stored(b_t),
                best[0],
                best[1],
                best[1] / best[0]
            );
        }
    }
}
