//! [`NativeBroadcastMul`]: a float product of two maps that both broadcast (the RCA's
//! channel weights `N×C×1×1` times its spatial weights `N×1×H×W`), which the rewrite
//! [`super::rewrite::native_broadcast_mul`] puts in place of tract's `Mul`.
//!
//! tract's broadcasting loop takes about 5 ns per output element on these shapes. Here
//! axes on which both operands behave alike (both full or both broadcast) are merged
//! first, so the inner loop runs over a contiguous run of one operand times one value or
//! run of the other. A product is a product: the bits are tract's.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

/// `a · b` with numpy broadcasting, both of rank `shape.len()`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NativeBroadcastMul {
    /// The output shape.
    pub shape: TVec<usize>,
}

/// The merged loop of one broadcast product: per axis, the output size and each
/// operand's stride (0 where it broadcasts).
#[derive(Debug, PartialEq, Eq)]
struct Plan {
    sizes: Vec<usize>,
    a: Vec<usize>,
    b: Vec<usize>,
}

/// The [`Plan`] of `a · b` into `out`, or `None` when the shapes do not broadcast to it.
fn plan(a: &[usize], b: &[usize], out: &[usize]) -> Option<Plan> {
    if a.len() != out.len() || b.len() != out.len() {
        return None;
    }
    // (size, a full?, b full?) per axis, unit axes dropped.
    let mut axes: Vec<(usize, bool, bool)> = Vec::new();
    for ((&x, &y), &o) in a.iter().zip(b).zip(out) {
        if !(x == o || x == 1) || !(y == o || y == 1) {
            return None;
        }
        if o == 1 {
            continue;
        }
        let (fa, fb) = (x == o, y == o);
        match axes.last_mut() {
            Some(last) if (last.1, last.2) == (fa, fb) => last.0 *= o,
            _ => axes.push((o, fa, fb)),
        }
    }
    // Row-major strides of each operand over the merged axes.
    let (mut sa, mut sb) = (vec![0; axes.len()], vec![0; axes.len()]);
    let (mut na, mut nb) = (1, 1);
    for (k, &(size, fa, fb)) in axes.iter().enumerate().rev() {
        if fa {
            sa[k] = na;
            na *= size;
        }
        if fb {
            sb[k] = nb;
            nb *= size;
        }
    }
    Some(Plan {
        sizes: axes.iter().map(|x| x.0).collect(),
        a: sa,
        b: sb,
    })
}

/// `out = a · b` over `plan` (slices sized by the caller).
fn run(plan: &Plan, a: &[f32], b: &[f32], out: &mut [f32]) {
    if out.is_empty() {
        return;
    }
    let Some((&inner, outer)) = plan.sizes.split_last() else {
        if let (Some(o), Some(x), Some(y)) = (out.first_mut(), a.first(), b.first()) {
            *o = x * y;
        }
        return;
    };
    let (ia, ib) = (plan.a[outer.len()], plan.b[outer.len()]);
    let mut index = vec![0usize; outer.len()];
    for row in out.chunks_exact_mut(inner) {
        let (oa, ob) = outer.iter().enumerate().fold((0, 0), |(x, y), (k, _)| {
            (x + index[k] * plan.a[k], y + index[k] * plan.b[k])
        });
        match (ia, ib) {
            (1, 1) => {
                for ((o, &x), &y) in row
                    .iter_mut()
                    .zip(&a[oa..oa + inner])
                    .zip(&b[ob..ob + inner])
                {
                    *o = x * y;
                }
            }
            (0, 1) => {
                let x = a[oa];
                for (o, &y) in row.iter_mut().zip(&b[ob..ob + inner]) {
                    *o = x * y;
                }
            }
            (1, 0) => {
                let y = b[ob];
                for (o, &x) in row.iter_mut().zip(&a[oa..oa + inner]) {
                    *o = x * y;
                }
            }
            _ => row.fill(a[oa] * b[ob]),
        }
        for k in (0..outer.len()).rev() {
            index[k] += 1;
            if index[k] < outer[k] {
                break;
            }
            index[k] = 0;
        }
    }
}

impl Op for NativeBroadcastMul {
    fn name(&self) -> StaticName {
        "NativeBroadcastMul".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("into {:?}", self.shape)])
    }

    op_as_typed_op!();
}

impl EvalOp for NativeBroadcastMul {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let (a, b) = args_2!(inputs);
        ensure!(
            a.datum_type() == f32::datum_type() && b.datum_type() == f32::datum_type(),
            "NativeBroadcastMul takes f32, got {:?} · {:?}",
            a.datum_type(),
            b.datum_type()
        );
        let Some(plan) = plan(a.shape(), b.shape(), &self.shape) else {
            bail!(
                "NativeBroadcastMul: {:?} · {:?} is not {:?}",
                a.shape(),
                b.shape(),
                self.shape
            )
        };
        let mut output = Tensor::zero::<f32>(&self.shape)?;
        {
            let (x, y) = (a.try_as_plain_ram()?, b.try_as_plain_ram()?);
            let mut view = output.try_as_plain_ram_mut()?;
            run(
                &plan,
                x.as_slice::<f32>()?,
                y.as_slice::<f32>()?,
                view.as_slice_mut::<f32>()?,
            );
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativeBroadcastMul {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [a, b] = inputs else {
            bail!("NativeBroadcastMul takes two inputs, got {}", inputs.len())
        };
        let (Some(sa), Some(sb)) = (a.shape.as_concrete(), b.shape.as_concrete()) else {
            bail!("NativeBroadcastMul needs concrete shapes, got {a:?} · {b:?}")
        };
        ensure!(
            a.datum_type == f32::datum_type()
                && b.datum_type == f32::datum_type()
                && plan(sa, sb, &self.shape).is_some(),
            "NativeBroadcastMul: {a:?} · {b:?} does not broadcast to {:?}",
            self.shape
        );
        Ok(tvec!(f32::fact(&*self.shape)))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition: every output index, each operand's index clamped where it is 1.
    fn reference(a: &Tensor, b: &Tensor, shape: &[usize]) -> Vec<f32> {
        let (x, y) = (
            a.to_plain_array_view::<f32>().unwrap(),
            b.to_plain_array_view::<f32>().unwrap(),
        );
        let n: usize = shape.iter().product();
        (0..n)
            .map(|mut flat| {
                let mut at = vec![0usize; shape.len()];
                for k in (0..shape.len()).rev() {
                    at[k] = flat % shape[k];
                    flat /= shape[k];
                }
                let pick = |dims: &[usize]| -> Vec<usize> {
                    at.iter()
                        .zip(dims)
                        .map(|(&i, &d)| if d == 1 { 0 } else { i })
                        .collect()
                };
                x[&*pick(a.shape())] * y[&*pick(b.shape())]
            })
            .collect()
    }

    fn ramp(shape: &[usize], seed: f32) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|i| ((i as f32 + seed) * 0.37).sin() * 3.0)
            .collect();
        Tensor::from_shape(shape, &v).unwrap()
    }

    #[test]
    fn every_broadcast_pattern_is_the_definition() {
        for (sa, sb) in [
            (vec![1, 7, 1, 1], vec![1, 1, 320, 7]),
            (vec![1, 320, 1, 1], vec![1, 1, 7, 7]),
            (vec![2, 3, 4, 5], vec![2, 3, 4, 5]),
            (vec![2, 1, 4, 1], vec![1, 3, 1, 5]),
            (vec![1, 1, 1, 1], vec![3, 1, 2, 1]),
            (vec![1, 1], vec![1, 1]),
            (vec![4, 1], vec![1, 6]),
        ] {
            let shape: TVec<usize> = sa.iter().zip(&sb).map(|(&x, &y)| x.max(y)).collect();
            let (a, b) = (ramp(&sa, 0.5), ramp(&sb, 9.0));
            let op = NativeBroadcastMul {
                shape: shape.clone(),
            };
            let facts = op
                .output_facts(&[&f32::fact(&*sa), &f32::fact(&*sb)])
                .unwrap();
            assert_eq!(facts[0].shape.as_concrete(), Some(&*shape));
            let got = op
                .eval(
                    &EvalContext::out_of_plan(),
                    tvec!(a.clone().into(), b.clone().into()),
                )
                .unwrap();
            let got = got[0].try_as_plain_ram().unwrap();
            let want = reference(&a, &b, &shape);
            let same = got
                .as_slice::<f32>()
                .unwrap()
                .iter()
                .zip(&want)
                .all(|(g, w)| g.to_bits() == w.to_bits());
            assert!(same, "{sa:?} · {sb:?}");
        }
    }

    #[test]
    fn shapes_that_do_not_broadcast_are_refused() {
        let op = NativeBroadcastMul {
            shape: tvec![1, 7, 3],
        };
        assert!(op
            .output_facts(&[&f32::fact([1, 6, 1]), &f32::fact([1, 1, 3])])
            .is_err());
        assert!(op
            .output_facts(&[&f32::fact([1, 7]), &f32::fact([1, 1, 3])])
            .is_err());
        assert!(op
            .output_facts(&[&i8::fact([1, 7, 1]), &f32::fact([1, 1, 3])])
            .is_err());
        let bad = tvec!(
            Tensor::zero::<f32>(&[1, 6, 1]).unwrap().into(),
            Tensor::zero::<f32>(&[1, 1, 3]).unwrap().into()
        );
        assert!(op.eval(&EvalContext::out_of_plan(), bad).is_err());
    }
}
