//! Reverse-mode automatic differentiation, small and explicit (docs/autodiff.md): a [`Tape`] is
//! recorded beside a [`Batch`]. Leaves are parameters (which want gradients) or constants; every
//! op records its output and a [`Backward`] that, given ∂L/∂output, records the kernels for
//! ∂L/∂input of each input. [`Tape::backward`] replays the nodes in reverse order and adds the
//! gradients that meet at one value (a tensor read by several ops) with the element-wise add
//! kernel, so every gradient is a deterministic sum in a fixed order.
//!
//! Ops of other crates (the 6D rotations and the loss of the biomechanical head, FK's VJP)
//! implement [`Backward`] themselves and join the tape with [`Tape::record`].

use crate::batch::Batch;
use crate::error::{EngineError, Result};
use crate::ops::{self, linear_grad, Act, Binary, Epilogue};
use crate::tensor::Tensor;

/// A value on the tape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var(usize);

impl Var {
    /// Its position on the tape (values are numbered in recording order).
    pub fn index(self) -> usize {
        self.0
    }
}

/// The reverse of one recorded op.
pub trait Backward {
    /// Name for error messages.
    fn name(&self) -> &'static str;

    /// Records the input gradients given `grad` = ∂L/∂output; one entry per input, `None` where
    /// the input needs none (`needs[i]` false) or the gradient is zero.
    fn backward(
        &self,
        batch: &mut Batch,
        grad: &Tensor,
        inputs: &[&Tensor],
        output: &Tensor,
        needs: &[bool],
    ) -> Result<Vec<Option<Tensor>>>;
}

struct Node {
    inputs: Vec<Var>,
    output: Var,
    op: Box<dyn Backward>,
}

/// The recorded values and ops of one forward.
#[derive(Default)]
pub struct Tape {
    values: Vec<Tensor>,
    needs: Vec<bool>,
    nodes: Vec<Node>,
}

/// Gradients of one [`Tape::backward`], by value.
pub struct Grads(Vec<Option<Tensor>>);

impl Grads {
    /// ∂L/∂`v`, `None` when the loss does not depend on it (or it wants none).
    pub fn get(&self, v: Var) -> Option<&Tensor> {
        self.0.get(v.0).and_then(Option::as_ref)
    }
}

impl Tape {
    /// An empty tape.
    pub fn new() -> Tape {
        Tape::default()
    }

    fn push(&mut self, t: Tensor, needs: bool) -> Var {
        self.values.push(t);
        self.needs.push(needs);
        Var(self.values.len() - 1)
    }

    /// A leaf that wants its gradient (a parameter).
    pub fn param(&mut self, t: Tensor) -> Var {
        self.push(t, true)
    }

    /// A leaf without a gradient (data, stop-gradient targets).
    pub fn constant(&mut self, t: Tensor) -> Var {
        self.push(t, false)
    }

    /// The tensor of `v`.
    pub fn value(&self, v: Var) -> &Tensor {
        &self.values[v.0]
    }

    /// Whether any gradient flows into `v`.
    pub fn needs_grad(&self, v: Var) -> bool {
        self.needs[v.0]
    }

    /// Records an op's `output` computed from `inputs`; it wants a gradient when any input does.
    pub fn record(&mut self, inputs: &[Var], output: Tensor, op: impl Backward + 'static) -> Var {
        let needs = inputs.iter().any(|v| self.needs[v.0]);
        let out = self.push(output, needs);
        if needs {
            self.nodes.push(Node { inputs: inputs.to_vec(), output: out, op: Box::new(op) });
        }
        out
    }

    /// `act(x·wᵀ + b)` with `w: [N, K]` (PyTorch's Linear); `act` is `None` or `Relu`.
    pub fn linear(&mut self, batch: &mut Batch, x: Var, w: Var, b: Option<Var>, act: Act) -> Result<Var> {
        if !matches!(act, Act::None | Act::Relu) {
            return Err(EngineError::Invalid { op: "tape linear", detail: format!("no backward for {act:?}") });
        }
        let y = ops::linear(
            batch,
            self.value(x),
            self.value(w),
            Epilogue { bias: b.map(|b| self.value(b)), act, ..Default::default() },
        )?;
        let mut inputs = vec![x, w];
        inputs.extend(b);
        Ok(self.record(&inputs, y, LinearBackward { relu: act == Act::Relu }))
    }

    /// Columns of `a: [M, A]` then `b: [M, B]` → `[M, A + B]`.
    pub fn concat_cols(&mut self, batch: &mut Batch, a: Var, b: Var) -> Result<Var> {
        let y = ops::concat(batch, &[self.value(a), self.value(b)], 1)?;
        Ok(self.record(&[a, b], y, ConcatBackward))
    }

    /// ∂`root`/∂(every value that wants one), seeded with `seed` = ∂L/∂root (root's shape).
    pub fn backward(&self, batch: &mut Batch, root: Var, seed: Tensor) -> Result<Grads> {
        seed.expect_shape("backward", "seed", self.value(root).shape())?;
        let mut grads: Vec<Option<Tensor>> = vec![None; self.values.len()];
        grads[root.0] = Some(seed);
        for node in self.nodes.iter().rev() {
            let Some(g) = grads[node.output.0].clone() else { continue };
            let inputs: Vec<&Tensor> = node.inputs.iter().map(|v| &self.values[v.0]).collect();
            let needs: Vec<bool> = node.inputs.iter().map(|v| self.needs[v.0]).collect();
            let got = node.op.backward(batch, &g, &inputs, &self.values[node.output.0], &needs)?;
            if got.len() != node.inputs.len() {
                return Err(EngineError::Invalid {
                    op: "backward",
                    detail: format!(
                        "{} returned {} gradients for {} inputs",
                        node.op.name(),
                        got.len(),
                        node.inputs.len()
                    ),
                });
            }
            for ((v, gi), need) in node.inputs.iter().zip(got).zip(needs) {
                let Some(gi) = gi.filter(|_| need) else { continue };
                gi.expect_shape(node.op.name(), "input gradient", self.values[v.0].shape())?;
                grads[v.0] = Some(match grads[v.0].take() {
                    Some(prev) => ops::add(batch, &prev, &gi)?,
                    None => gi,
                });
            }
        }
        Ok(Grads(grads))
    }
}

struct LinearBackward {
    relu: bool,
}

impl Backward for LinearBackward {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn backward(
        &self,
        batch: &mut Batch,
        grad: &Tensor,
        inputs: &[&Tensor],
        output: &Tensor,
        needs: &[bool],
    ) -> Result<Vec<Option<Tensor>>> {
        let g = if self.relu { ops::elementwise::binary(batch, grad, output, Binary::ReluGrad)? } else { grad.clone() };
        let (x, w) = (inputs[0], inputs[1]);
        let dx = if needs[0] { Some(ops::matmul(batch, &g, w, Epilogue::default())?) } else { None };
        let dw = if needs[1] { Some(linear_grad::weight_grad(batch, &g, x, None)?) } else { None };
        let mut out = vec![dx, dw];
        if inputs.len() == 3 {
            out.push(if needs[2] { Some(linear_grad::bias_grad(batch, &g, None)?) } else { None });
        }
        Ok(out)
    }
}

struct ConcatBackward;

impl Backward for ConcatBackward {
    fn name(&self) -> &'static str {
        "concat"
    }

    fn backward(
        &self,
        batch: &mut Batch,
        grad: &Tensor,
        inputs: &[&Tensor],
        _output: &Tensor,
        needs: &[bool],
    ) -> Result<Vec<Option<Tensor>>> {
        let wa = inputs[0].dim(-1);
        let wb = inputs[1].dim(-1);
        let a = if needs[0] { Some(ops::slice(batch, grad, 1, 0, wa)?) } else { None };
        let b = if needs[1] { Some(ops::slice(batch, grad, 1, wa, wb)?) } else { None };
        Ok(vec![a, b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::matmul::cpu as mm;
    use crate::testing::{gpu, Rng};

    /// A two-layer MLP with a shared input, L = Σ c ⊙ (mlp_1(z) + mlp_2(z)), z = [x, u·Pᵀ]:
    /// every parameter's gradient from the tape against central differences of the CPU forward.
    #[test]
    fn mlp_gradients_match_finite_differences() {
        let (_g, gpu) = gpu();
        let mut rng = Rng::new(31);
        let (m, dx, du, h, o) = (3usize, 4usize, 2usize, 5usize, 3usize);
        let z = dx + du;
        let x = rng.vec(m * dx, -1.0, 1.0);
        let u = rng.vec(m * du, -1.0, 1.0);
        let c = rng.vec(m * o, -1.0, 1.0);
        // Parameters: P [du, du], pb, then two MLPs (W0 [h, z], b0, W2 [o, h], b2).
        let shapes: Vec<Vec<usize>> = vec![
            vec![du, du],
            vec![du],
            vec![h, z],
            vec![h],
            vec![o, h],
            vec![o],
            vec![h, z],
            vec![h],
            vec![o, h],
            vec![o],
        ];
        let params: Vec<Vec<f32>> = shapes.iter().map(|s| rng.vec(s.iter().product(), -0.8, 0.8)).collect();
        let forward = |p: &[Vec<f32>]| -> f64 {
            let lin = |a: &[f32], w: &[f32], b: &[f32], k: usize, n: usize, relu: bool| {
                let ep =
                    mm::Epilogue { bias: Some(b), act: if relu { Act::Relu } else { Act::None }, ..Default::default() };
                mm::matmul(a, w, 1, false, m, k, n, crate::ops::Layout::Bt, ep)
            };
            let proj = lin(&u, &p[0], &p[1], du, du, false);
            let zz: Vec<f32> = (0..m)
                .flat_map(|r| x[r * dx..(r + 1) * dx].iter().chain(&proj[r * du..(r + 1) * du]).copied())
                .collect();
            let mut y = vec![0.0f32; m * o];
            for k in [2, 6] {
                let hh = lin(&zz, &p[k], &p[k + 1], z, h, true);
                let yy = lin(&hh, &p[k + 2], &p[k + 3], h, o, false);
                y.iter_mut().zip(yy).for_each(|(a, b)| *a += b);
            }
            y.iter().zip(&c).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
        };
        let mut tape = Tape::new();
        let mut b = Batch::new(&gpu);
        let vars: Vec<Var> =
            params.iter().zip(&shapes).map(|(p, s)| tape.param(Tensor::from_f32(&gpu, s, p).unwrap())).collect();
        let xv = tape.constant(Tensor::from_f32(&gpu, &[m, dx], &x).unwrap());
        let uv = tape.constant(Tensor::from_f32(&gpu, &[m, du], &u).unwrap());
        let proj = tape.linear(&mut b, uv, vars[0], Some(vars[1]), Act::None).unwrap();
        let zv = tape.concat_cols(&mut b, xv, proj).unwrap();
        let mut outs = Vec::new();
        for k in [2, 6] {
            let hv = tape.linear(&mut b, zv, vars[k], Some(vars[k + 1]), Act::Relu).unwrap();
            outs.push(tape.linear(&mut b, hv, vars[k + 2], Some(vars[k + 3]), Act::None).unwrap());
        }
        // Sum the two heads through a tiny custom op to exercise `record`.
        struct Sum;
        impl Backward for Sum {
            fn name(&self) -> &'static str {
                "sum"
            }
            fn backward(
                &self,
                _: &mut Batch,
                g: &Tensor,
                _: &[&Tensor],
                _: &Tensor,
                _: &[bool],
            ) -> Result<Vec<Option<Tensor>>> {
                Ok(vec![Some(g.clone()), Some(g.clone())])
            }
        }
        let y = ops::add(&mut b, tape.value(outs[0]), tape.value(outs[1])).unwrap();
        let yv = tape.record(&[outs[0], outs[1]], y, Sum);
        let grads = tape.backward(&mut b, yv, Tensor::from_f32(&gpu, &[m, o], &c).unwrap()).unwrap();
        b.submit();
        assert!(grads.get(xv).is_none(), "a constant got a gradient");
        let hstep = 1e-2f32;
        for (k, v) in vars.iter().enumerate() {
            let g = grads.get(*v).unwrap().read_f32().unwrap();
            for i in 0..params[k].len() {
                let mut pp = params.clone();
                pp[k][i] += hstep;
                let fp = forward(&pp);
                pp[k][i] -= 2.0 * hstep;
                let fm = forward(&pp);
                let fd = (fp - fm) / (2.0 * f64::from(hstep));
                assert!(
                    (fd - f64::from(g[i])).abs() < 2e-3 * (1.0 + fd.abs()),
                    "param {k}[{i}]: tape {} vs fd {fd}",
                    g[i]
                );
            }
        }
    }

    #[test]
    fn linear_refuses_an_activation_without_a_backward() {
        let (_g, gpu) = gpu();
        let mut tape = Tape::new();
        let x = tape.constant(Tensor::from_f32(&gpu, &[1, 2], &[1.0, 2.0]).unwrap());
        let w = tape.param(Tensor::from_f32(&gpu, &[1, 2], &[1.0, 2.0]).unwrap());
        let mut b = Batch::new(&gpu);
        let e = tape.linear(&mut b, x, w, None, Act::Gelu).err().unwrap().to_string();
        assert!(e.contains("Gelu"), "{e}");
    }
}
