//! Layout changes: permute/transpose, slice along any axis, concat, and row gather.
//!
//! One strided-copy kernel (`shaders/layout.wgsl`) serves all of them: the host describes an
//! index space and the source and destination strides of each axis, after merging the axes that
//! stay adjacent in both, so a contiguous copy runs as a rank-1 loop. The kernel moves raw 32-bit
//! words, hence one pipeline per rank for both F32 and U32 tensors; packed halves (two per word)
//! are refused.

use crate::batch::{grid, Batch};
use crate::contract::{Contract, WgslStruct};
use crate::error::{EngineError, Result};
use crate::registry::Kernel;
use crate::tensor::{DType, Tensor};

use super::{bytes_of, index_u32};

const KERNEL: Kernel = Kernel {
    name: "layout",
    source: include_str!("../../../shaders/layout.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL],
    unchecked: false,
};

/// Highest tensor rank the layout ops take.
pub const MAX_RANK: usize = 6;

/// Axis slots in the kernel parameters (two `vec4<u32>`).
const SLOTS: usize = 8;

crate::gpu_struct! {
    struct Params {
        n: u32,
        off_x: u32,
        off_o: u32,
        off_i: u32,
        // Innermost axis first.
        dims: [[u32; 4]; 2],
        xstride: [[u32; 4]; 2],
        ostride: [[u32; 4]; 2],
    }
}

/// Row-major strides of a contiguous tensor of `shape`, in elements.
fn contiguous_strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for k in (0..shape.len().saturating_sub(1)).rev() {
        s[k] = s[k + 1] * shape[k + 1];
    }
    s
}

fn check_input(op: &'static str, what: &'static str, t: &Tensor) -> Result<()> {
    if t.dtype() == DType::F16Packed {
        return Err(EngineError::DType {
            op,
            what,
            got: t.dtype(),
            expected: "F32 or U32 (packed halves share words)",
        });
    }
    if t.shape().len() > MAX_RANK {
        return Err(EngineError::Invalid {
            op,
            detail: format!("{what} has rank {} ({:?}); at most {MAX_RANK} is supported", t.shape().len(), t.shape()),
        });
    }
    Ok(())
}

/// An index space (outermost axis first) with the source and destination stride of each axis.
/// Every rank the strided copy is built for, and the gather.
pub(crate) fn contract() -> Contract {
    let mut builds: Vec<crate::registry::Defines> = (1..=SLOTS).map(|r| vec![("RANK", r.to_string())]).collect();
    builds.push(vec![("GATHER", "1".into())]);
    Contract { kernel: KERNEL, entries: vec!["main"], builds, structs: vec![Params::layout()] }
}

struct Plan {
    dims: Vec<usize>,
    xstride: Vec<usize>,
    ostride: Vec<usize>,
}

impl Plan {
    /// Drop unit axes and fuse neighbours that are adjacent in both source and destination, so
    /// the kernel does as few divisions per element as the copy allows.
    fn merged(&self) -> Vec<(usize, usize, usize)> {
        let mut axes: Vec<(usize, usize, usize)> = Vec::with_capacity(self.dims.len());
        for k in 0..self.dims.len() {
            let (d, xs, os) = (self.dims[k], self.xstride[k], self.ostride[k]);
            if d == 1 {
                continue;
            }
            if let Some(last) = axes.last_mut() {
                if last.1 == xs * d && last.2 == os * d {
                    *last = (last.0 * d, xs, os);
                    continue;
                }
            }
            axes.push((d, xs, os));
        }
        if axes.is_empty() {
            axes.push((1, 0, 0));
        }
        axes
    }
}

/// Record one strided copy from `x` (starting `x_start` elements into the view) into `out`
/// (starting `o_start` elements into the view).
fn strided_copy(
    batch: &mut Batch,
    op: &'static str,
    (x, x_start): (&Tensor, usize),
    (out, o_start): (&Tensor, usize),
    plan: &Plan,
) -> Result<()> {
    let n: usize = plan.dims.iter().product();
    if n == 0 {
        return Ok(());
    }
    let axes = plan.merged();
    if axes.len() > SLOTS {
        return Err(EngineError::Invalid {
            op,
            detail: format!("{} axes remain after merging; at most {SLOTS} fit the kernel", axes.len()),
        });
    }
    let mut p = Params {
        n: index_u32(op, "element count", n)?,
        off_x: index_u32(op, "source offset", x.bind_range("x")?.word_offset as usize + x_start)?,
        off_o: index_u32(op, "destination offset", out.bind_range("out")?.word_offset as usize + o_start)?,
        off_i: 0,
        dims: [[1; 4]; 2],
        xstride: [[0; 4]; 2],
        ostride: [[0; 4]; 2],
    };
    for (slot, &(d, xs, os)) in axes.iter().rev().enumerate() {
        // The kernel reads the slots as two vec4 words (uniform arrays need 16-byte strides).
        let (w, c) = (slot / 4, slot % 4);
        p.dims[w][c] = index_u32(op, "axis size", d)?;
        p.xstride[w][c] = index_u32(op, "source stride", xs)?;
        p.ostride[w][c] = index_u32(op, "destination stride", os)?;
    }
    let gpu = batch.gpu().clone();
    let pipe = gpu.pipeline(&KERNEL, "main", &[("RANK", axes.len().to_string())])?;
    batch.dispatch(&pipe, bytes_of(&p), &[("x", x), ("out", out)], grid(&gpu, p.n.div_ceil(256)))
}

/// Record `x` with its axes reordered: output axis `k` is input axis `perm[k]`
/// (e.g. `[0, 2, 1, 3]` turns `[B, N, H, D]` into `[B, H, N, D]`).
pub fn permute(batch: &mut Batch, x: &Tensor, perm: &[usize]) -> Result<Tensor> {
    check_input("permute", "x", x)?;
    let shape = x.shape();
    let mut seen = vec![false; shape.len()];
    let valid =
        perm.len() == shape.len() && perm.iter().all(|&a| a < shape.len() && !std::mem::replace(&mut seen[a], true));
    if !valid {
        return Err(EngineError::Invalid {
            op: "permute",
            detail: format!("{perm:?} is not a permutation of the {} axes of x {shape:?}", shape.len()),
        });
    }
    let out_shape: Vec<usize> = perm.iter().map(|&a| shape[a]).collect();
    let out = Tensor::empty(batch.gpu(), &out_shape, x.dtype())?;
    let xs = contiguous_strides(shape);
    let plan = Plan {
        xstride: perm.iter().map(|&a| xs[a]).collect(),
        ostride: contiguous_strides(&out_shape),
        dims: out_shape,
    };
    strided_copy(batch, "permute", (x, 0), (&out, 0), &plan)?;
    Ok(out)
}

/// Record `x` with axes `a` and `b` swapped.
pub fn transpose(batch: &mut Batch, x: &Tensor, a: usize, b: usize) -> Result<Tensor> {
    let rank = x.shape().len();
    if a >= rank || b >= rank {
        return Err(EngineError::Invalid {
            op: "transpose",
            detail: format!("axes {a} and {b} for x {:?} of rank {rank}", x.shape()),
        });
    }
    let mut perm: Vec<usize> = (0..rank).collect();
    perm.swap(a, b);
    permute(batch, x, &perm)
}

/// Record a contiguous copy of `start..start + len` along `axis` of `x`.
pub fn slice(batch: &mut Batch, x: &Tensor, axis: usize, start: usize, len: usize) -> Result<Tensor> {
    check_input("slice", "x", x)?;
    let shape = x.shape();
    if axis >= shape.len() {
        return Err(EngineError::Invalid {
            op: "slice",
            detail: format!("axis {axis} of x {shape:?} (rank {})", shape.len()),
        });
    }
    if start.checked_add(len).is_none_or(|end| end > shape[axis]) {
        return Err(EngineError::Shape {
            op: "slice",
            detail: format!(
                "range {start}..{} along axis {axis} of x {shape:?} (size {})",
                start.saturating_add(len),
                shape[axis]
            ),
        });
    }
    let mut out_shape = shape.to_vec();
    out_shape[axis] = len;
    let out = Tensor::empty(batch.gpu(), &out_shape, x.dtype())?;
    let xs = contiguous_strides(shape);
    let x_start = start * xs[axis];
    let plan = Plan { xstride: xs, ostride: contiguous_strides(&out_shape), dims: out_shape };
    strided_copy(batch, "slice", (x, x_start), (&out, 0), &plan)?;
    Ok(out)
}

/// Record the concatenation of `xs` along `axis`; all other axes and the dtype must agree.
pub fn concat(batch: &mut Batch, xs: &[&Tensor], axis: usize) -> Result<Tensor> {
    let first = *xs.first().ok_or_else(|| EngineError::Invalid { op: "concat", detail: "no inputs".into() })?;
    for x in xs {
        check_input("concat", "input", x)?;
    }
    let rank = first.shape().len();
    if axis >= rank {
        return Err(EngineError::Invalid {
            op: "concat",
            detail: format!("axis {axis} of input 0 {:?} (rank {rank})", first.shape()),
        });
    }
    let expected: Vec<String> = first
        .shape()
        .iter()
        .enumerate()
        .map(|(k, d)| if k == axis { "*".to_string() } else { d.to_string() })
        .collect();
    let mut total = 0usize;
    for (i, x) in xs.iter().enumerate() {
        if x.dtype() != first.dtype() {
            return Err(EngineError::Invalid {
                op: "concat",
                detail: format!("input {i} has dtype {:?} but input 0 has {:?}", x.dtype(), first.dtype()),
            });
        }
        let s = x.shape();
        if s.len() != rank || (0..rank).any(|k| k != axis && s[k] != first.shape()[k]) {
            return Err(EngineError::Shape {
                op: "concat",
                detail: format!(
                    "input {i} has shape {s:?}, expected [{}] (concat along axis {axis})",
                    expected.join(", ")
                ),
            });
        }
        total += s[axis];
    }
    let mut out_shape = first.shape().to_vec();
    out_shape[axis] = total;
    let out = Tensor::empty(batch.gpu(), &out_shape, first.dtype())?;
    let os = contiguous_strides(&out_shape);
    let mut at = 0;
    for x in xs {
        let plan = Plan { dims: x.shape().to_vec(), xstride: contiguous_strides(x.shape()), ostride: os.clone() };
        strided_copy(batch, "concat", (x, 0), (&out, at * os[axis]), &plan)?;
        at += x.shape()[axis];
    }
    Ok(out)
}

/// Record `out[r, :] = table[idx[r], :]` for a `[R, C]` table and U32 indices `[n]`.
///
/// An index ≥ R yields a row of zeros: the kernel cannot raise an error, so callers that need
/// to reject bad indices must check them on the host.
pub fn gather_rows(batch: &mut Batch, table: &Tensor, idx: &Tensor) -> Result<Tensor> {
    check_input("gather_rows", "table", table)?;
    idx.expect_dtype("gather_rows", "idx", DType::U32)?;
    let &[rows, cols] = table.shape() else {
        return Err(EngineError::Shape {
            op: "gather_rows",
            detail: format!("table has shape {:?}, expected [rows, cols]", table.shape()),
        });
    };
    let &[n] = idx.shape() else {
        return Err(EngineError::Shape {
            op: "gather_rows",
            detail: format!("idx has shape {:?}, expected [n]", idx.shape()),
        });
    };
    let out = Tensor::empty(batch.gpu(), &[n, cols], table.dtype())?;
    let total = n * cols;
    if total == 0 {
        return Ok(out);
    }
    index_u32("gather_rows", "table size", rows * cols)?;
    let mut dims = [[0; 4]; 2];
    dims[0][0] = index_u32("gather_rows", "cols", cols)?;
    dims[0][1] = index_u32("gather_rows", "rows", rows)?;
    let p = Params {
        n: index_u32("gather_rows", "output size", total)?,
        off_x: table.bind_range("table")?.word_offset,
        off_o: out.bind_range("out")?.word_offset,
        off_i: idx.bind_range("idx")?.word_offset,
        dims,
        xstride: [[0; 4]; 2],
        ostride: [[0; 4]; 2],
    };
    let gpu = batch.gpu().clone();
    let pipe = gpu.pipeline(&KERNEL, "main", &[("GATHER", "1".into())])?;
    batch.dispatch(
        &pipe,
        bytes_of(&p),
        &[("table", table), ("idx", idx), ("out", &out)],
        grid(&gpu, p.n.div_ceil(256)),
    )?;
    Ok(out)
}

/// Plain-Rust references (any element type).
pub mod cpu {
    use super::contiguous_strides;

    /// Axes reordered: output axis `k` is input axis `perm[k]`.
    pub fn permute<T: Copy>(x: &[T], shape: &[usize], perm: &[usize]) -> Vec<T> {
        let xs = contiguous_strides(shape);
        let out_shape: Vec<usize> = perm.iter().map(|&a| shape[a]).collect();
        let n: usize = out_shape.iter().product();
        (0..n)
            .map(|o| {
                let (mut rem, mut src) = (o, 0);
                for k in (0..out_shape.len()).rev() {
                    src += rem % out_shape[k] * xs[perm[k]];
                    rem /= out_shape[k];
                }
                x[src]
            })
            .collect()
    }

    /// `start..start + len` along `axis`.
    pub fn slice<T: Copy>(x: &[T], shape: &[usize], axis: usize, start: usize, len: usize) -> Vec<T> {
        let outer: usize = shape[..axis].iter().product();
        let inner: usize = shape[axis + 1..].iter().product();
        let mut out = Vec::with_capacity(outer * len * inner);
        for o in 0..outer {
            let base = (o * shape[axis] + start) * inner;
            out.extend_from_slice(&x[base..base + len * inner]);
        }
        out
    }

    /// Concatenation of `(data, shape)` pairs along `axis`.
    pub fn concat<T: Copy>(xs: &[(&[T], &[usize])], axis: usize) -> Vec<T> {
        let outer: usize = xs[0].1[..axis].iter().product();
        let mut out = Vec::new();
        for o in 0..outer {
            for (x, s) in xs {
                let chunk: usize = s[axis..].iter().product();
                out.extend_from_slice(&x[o * chunk..(o + 1) * chunk]);
            }
        }
        out
    }

    /// Rows `idx` of a `[_, cols]` table; an index past the end gives a row of `T::default()`.
    pub fn gather_rows<T: Copy + Default>(table: &[T], cols: usize, idx: &[u32]) -> Vec<T> {
        let rows = table.len() / cols.max(1);
        let mut out = Vec::with_capacity(idx.len() * cols);
        for &i in idx {
            let i = i as usize;
            if i < rows {
                out.extend_from_slice(&table[i * cols..(i + 1) * cols]);
            } else {
                out.extend(std::iter::repeat_n(T::default(), cols));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{gpu, Rng};
    use crate::Gpu;

    fn numel(shape: &[usize]) -> usize {
        shape.iter().product()
    }

    /// `shape` filled with distinct values, uploaded behind `pad` leading rows so the view starts
    /// at an unaligned element offset when `pad > 0`.
    fn upload(gpu: &Gpu, rng: &mut Rng, shape: &[usize], pad: usize) -> (Vec<f32>, Tensor) {
        let row: usize = numel(&shape[1..]);
        let data = rng.vec((shape[0] + pad) * row, -100.0, 100.0);
        let mut big_shape = shape.to_vec();
        big_shape[0] += pad;
        let t = Tensor::from_f32(gpu, &big_shape, &data).unwrap().narrow(pad, shape[0]).unwrap();
        (data[pad * row..].to_vec(), t)
    }

    fn run<F: FnOnce(&mut Batch) -> Result<Tensor>>(gpu: &Gpu, f: F) -> Tensor {
        let mut b = Batch::new(gpu);
        let o = f(&mut b).unwrap();
        b.submit();
        o
    }

    #[test]
    fn permute_matches_cpu_for_ranks_one_to_six() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(21);
        let cases: &[(&[usize], &[usize])] = &[
            (&[1029], &[0]),
            (&[257, 7], &[1, 0]),
            (&[7, 1, 5], &[2, 0, 1]),
            (&[2, 7, 3, 5], &[0, 2, 1, 3]),
            (&[2, 3, 1, 4, 7], &[4, 2, 0, 3, 1]),
            (&[2, 1, 3, 2, 2, 3], &[5, 4, 3, 2, 1, 0]),
            (&[1, 1, 1], &[2, 1, 0]),
        ];
        for &(shape, perm) in cases {
            for pad in [0, 1] {
                let (x, t) = upload(&gpu, &mut rng, shape, pad);
                let o = run(&gpu, |b| permute(b, &t, perm));
                let want_shape: Vec<usize> = perm.iter().map(|&a| shape[a]).collect();
                assert_eq!(o.shape(), &want_shape[..]);
                assert_eq!(
                    o.read_f32().unwrap(),
                    cpu::permute(&x, shape, perm),
                    "permute {shape:?} by {perm:?}, pad {pad}"
                );
            }
        }
    }

    #[test]
    fn permute_and_transpose_copy_u32_exactly() {
        let (_g, gpu) = gpu();
        let x: Vec<u32> = (0..3 * 257u32).map(|i: u32| i.wrapping_mul(2_654_435_761).wrapping_add(i)).collect();
        let t = Tensor::from_u32(&gpu, &[3, 257], &x).unwrap();
        let o = run(&gpu, |b| transpose(b, &t, 0, 1));
        assert_eq!(o.dtype(), DType::U32);
        assert_eq!(o.shape(), &[257, 3]);
        assert_eq!(o.read_u32().unwrap(), cpu::permute(&x, &[3, 257], &[1, 0]));
        let t3 = Tensor::from_u32(&gpu, &[3, 1, 257], &x).unwrap();
        let o = run(&gpu, |b| transpose(b, &t3, 0, 2));
        assert_eq!(o.read_u32().unwrap(), cpu::permute(&x, &[3, 1, 257], &[2, 1, 0]));
    }

    #[test]
    fn slice_matches_cpu_along_every_axis() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(22);
        let cases: &[(&[usize], usize, usize, usize)] = &[
            (&[1029], 0, 5, 1019),
            (&[1029], 0, 1028, 1),
            (&[7, 257, 3], 0, 2, 3),
            (&[7, 257, 3], 1, 100, 157),
            (&[7, 257, 3], 2, 1, 1),
            (&[7, 257, 3], 2, 0, 3),
            (&[2, 3, 1, 7, 5], 3, 6, 1),
            (&[2, 3, 1, 7, 5], 1, 1, 0),
        ];
        for &(shape, axis, start, len) in cases {
            for pad in [0, 3] {
                let (x, t) = upload(&gpu, &mut rng, shape, pad);
                let o = run(&gpu, |b| slice(b, &t, axis, start, len));
                let mut want_shape = shape.to_vec();
                want_shape[axis] = len;
                assert_eq!(o.shape(), &want_shape[..]);
                assert_eq!(
                    o.read_f32().unwrap(),
                    cpu::slice(&x, shape, axis, start, len),
                    "slice {shape:?} axis {axis} {start}+{len}, pad {pad}"
                );
            }
        }
    }

    #[test]
    fn concat_matches_cpu_along_every_axis() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(23);
        for axis in 0..3 {
            let sizes = [1usize, 7, 257];
            let shapes: Vec<Vec<usize>> = sizes
                .iter()
                .map(|&s| {
                    let mut sh = vec![3, 2, 5];
                    sh[axis] = s;
                    sh
                })
                .collect();
            let ins: Vec<(Vec<f32>, Tensor)> =
                shapes.iter().enumerate().map(|(i, s)| upload(&gpu, &mut rng, s, i)).collect();
            let refs: Vec<&Tensor> = ins.iter().map(|(_, t)| t).collect();
            let o = run(&gpu, |b| concat(b, &refs, axis));
            let mut want_shape = [3, 2, 5];
            want_shape[axis] = sizes.iter().sum();
            assert_eq!(o.shape(), &want_shape[..]);
            let host: Vec<(&[f32], &[usize])> = ins.iter().zip(&shapes).map(|((d, _), s)| (&d[..], &s[..])).collect();
            assert_eq!(o.read_f32().unwrap(), cpu::concat(&host, axis), "concat along {axis}");
        }
        // U32, rank 1, with an empty input in the middle.
        let a = Tensor::from_u32(&gpu, &[1029], &(0..1029).collect::<Vec<u32>>()).unwrap();
        let e = Tensor::from_u32(&gpu, &[0], &[]).unwrap();
        let c = Tensor::from_u32(&gpu, &[7], &[9, 8, 7, 6, 5, 4, 3]).unwrap();
        let o = run(&gpu, |b| concat(b, &[&a, &e, &c], 0));
        let mut want: Vec<u32> = (0..1029).collect();
        want.extend([9, 8, 7, 6, 5, 4, 3]);
        assert_eq!(o.read_u32().unwrap(), want);
    }

    #[test]
    fn gather_rows_matches_cpu_and_zeroes_out_of_range() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(24);
        for &(rows, cols, pad) in &[(257usize, 7usize, 1usize), (1, 1, 0), (7, 257, 2)] {
            let (table, t) = upload(&gpu, &mut rng, &[rows, cols], pad);
            let mut idx: Vec<u32> = (0..1029).map(|_| (rng.next_u64() % rows as u64) as u32).collect();
            idx[3] = rows as u32;
            idx[100] = u32::MAX;
            idx[1028] = rows as u32 + 1000;
            let ti = Tensor::from_u32(&gpu, &[idx.len()], &idx).unwrap().narrow(1, idx.len() - 1).unwrap();
            let o = run(&gpu, |b| gather_rows(b, &t, &ti));
            assert_eq!(o.shape(), &[idx.len() - 1, cols]);
            let got = o.read_f32().unwrap();
            assert_eq!(got, cpu::gather_rows(&table, cols, &idx[1..]), "gather {rows}x{cols}");
            assert!(got[2 * cols..3 * cols].iter().all(|&v| v == 0.0));
        }
        let tu = Tensor::from_u32(&gpu, &[3, 2], &[1, 2, 3, 4, 5, 6]).unwrap();
        let ti = Tensor::from_u32(&gpu, &[4], &[2, 0, 3, 2]).unwrap();
        let o = run(&gpu, |b| gather_rows(b, &tu, &ti));
        assert_eq!(o.read_u32().unwrap(), vec![5, 6, 1, 2, 0, 0, 5, 6]);
    }

    #[test]
    fn layout_ops_refuse_bad_arguments() {
        let (_g, gpu) = gpu();
        let x = Tensor::from_f32(&gpu, &[2, 3, 4], &[0.0; 24]).unwrap();
        let mut b = Batch::new(&gpu);
        for perm in [&[0usize, 1][..], &[0, 1, 1], &[0, 1, 3], &[0, 1, 2, 3]] {
            let e = permute(&mut b, &x, perm).unwrap_err().to_string();
            assert!(e.contains("not a permutation") && e.contains("[2, 3, 4]"), "{e}");
        }
        let e = transpose(&mut b, &x, 0, 3).unwrap_err().to_string();
        assert!(e.contains("rank 3"), "{e}");
        let e = slice(&mut b, &x, 1, 2, 2).unwrap_err().to_string();
        assert!(e.contains("2..4") && e.contains("axis 1") && e.contains("size 3"), "{e}");
        let e = slice(&mut b, &x, 1, usize::MAX, 2).unwrap_err().to_string();
        assert!(e.contains("axis 1"), "{e}");
        let e = slice(&mut b, &x, 3, 0, 1).unwrap_err().to_string();
        assert!(e.contains("axis 3"), "{e}");
        let ok = Tensor::from_f32(&gpu, &[2, 5, 4], &[0.0; 40]).unwrap();
        let bad = Tensor::from_f32(&gpu, &[2, 5, 3], &[0.0; 30]).unwrap();
        let e = concat(&mut b, &[&x, &ok, &bad], 1).unwrap_err().to_string();
        assert!(e.contains("input 2") && e.contains("[2, 5, 3]") && e.contains("[2, *, 4]"), "{e}");
        let u = Tensor::from_u32(&gpu, &[2, 3, 4], &[0; 24]).unwrap();
        let e = concat(&mut b, &[&x, &u], 0).unwrap_err().to_string();
        assert!(e.contains("input 1") && e.contains("U32"), "{e}");
        assert!(concat(&mut b, &[], 0).is_err());
        let h = Tensor::from_f32_as_f16(&gpu, &[2, 2], &[0.0; 4]).unwrap();
        let e = permute(&mut b, &h, &[1, 0]).unwrap_err();
        assert!(matches!(e, EngineError::DType { .. }), "{e}");
        let r7 = Tensor::from_f32(&gpu, &[1; 7], &[0.0]).unwrap();
        let e = permute(&mut b, &r7, &[0, 1, 2, 3, 4, 5, 6]).unwrap_err().to_string();
        assert!(e.contains("rank 7"), "{e}");
        let fi = Tensor::from_f32(&gpu, &[2], &[0.0; 2]).unwrap();
        let e = gather_rows(&mut b, &x.reshape(&[6, 4]).unwrap(), &fi).unwrap_err();
        assert!(matches!(e, EngineError::DType { what: "idx", .. }), "{e}");
        let ui = Tensor::from_u32(&gpu, &[2], &[0; 2]).unwrap();
        let e = gather_rows(&mut b, &x, &ui).unwrap_err().to_string();
        assert!(e.contains("table") && e.contains("[2, 3, 4]"), "{e}");
        assert!(b.is_empty());
    }
}
