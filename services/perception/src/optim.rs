//! AdamW with global gradient-norm clipping and a one-cycle learning-rate schedule.

use crate::config::TrainConfig;

/// What the optimiser needs from a trainable tensor (implemented for the network's `Param`).
pub trait TrainableParam {
    fn name(&self) -> &str;
    fn shape(&self) -> &[usize];
    fn value(&self) -> &[f32];
    fn grad(&self) -> &[f32];
    /// Value (mutable) and gradient together.
    fn value_and_grad(&mut self) -> (&mut [f32], &[f32]);
    /// Whether weight decay applies (weights yes, biases no).
    fn decays(&self) -> bool {
        self.shape().len() > 1
    }
}

/// One-cycle schedule (PyTorch `OneCycleLR`, cosine): warms from `lr_max / div` to `lr_max` over
/// `pct_start` of the steps, then anneals to `lr_max / (div · final_div)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneCycle {
    pub lr_max: f32,
    pub total_steps: u64,
    pub pct_start: f32,
    pub div_factor: f32,
    pub final_div_factor: f32,
}

impl OneCycle {
    pub fn new(cfg: &TrainConfig, total_steps: u64) -> Self {
        Self {
            lr_max: cfg.lr_max,
            total_steps: total_steps.max(1),
            pct_start: cfg.pct_start,
            div_factor: cfg.div_factor,
            final_div_factor: cfg.final_div_factor,
        }
    }

    /// Learning rate of step `step` (0-based); steps past the end keep the final rate.
    pub fn lr(&self, step: u64) -> f32 {
        let lr0 = self.lr_max / self.div_factor;
        let lr_end = lr0 / self.final_div_factor;
        let t = step.min(self.total_steps - 1) as f64;
        let warm = ((self.pct_start as f64) * self.total_steps as f64 - 1.0).max(0.0);
        let cos = |from: f32, to: f32, frac: f64| {
            let c = 0.5 * (1.0 + (std::f64::consts::PI * frac.clamp(0.0, 1.0)).cos());
            (to as f64 + (from as f64 - to as f64) * c) as f32
        };
        if t < warm {
            cos(lr0, self.lr_max, t / warm)
        } else {
            let rest = (self.total_steps as f64 - 1.0 - warm).max(1.0);
            cos(self.lr_max, lr_end, (t - warm) / rest)
        }
    }
}

/// AdamW (decoupled weight decay) with bias correction.
#[derive(Debug, Clone)]
pub struct AdamW {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
    pub clip_norm: f32,
    /// Steps taken so far.
    pub step: u64,
    /// First and second moments, one buffer per parameter tensor.
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

/// What one optimiser step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    pub lr: f32,
}

impl AdamW {
    pub fn new<P: TrainableParam>(cfg: &TrainConfig, params: &[P]) -> Self {
        Self {
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            eps: 1e-8,
            weight_decay: cfg.weight_decay,
            clip_norm: cfg.grad_clip_norm,
            step: 0,
            m: params.iter().map(|p| vec![0.0; p.value().len()]).collect(),
            v: params.iter().map(|p| vec![0.0; p.value().len()]).collect(),
        }
    }

    /// Global L2 norm of all gradients.
    pub fn grad_norm<P: TrainableParam>(params: &[P]) -> f32 {
        let s: f64 = params
            .iter()
            .map(|p| {
                p.grad()
                    .iter()
                    .map(|&g| (g as f64) * (g as f64))
                    .sum::<f64>()
            })
            .sum();
        s.sqrt() as f32
    }

    /// One update with learning rate `lr`; gradients are clipped to `clip_norm` on the fly
    /// (the stored gradients are left untouched). A non-finite gradient skips the step.
    pub fn update<P: TrainableParam>(&mut self, params: &mut [P], lr: f32) -> StepInfo {
        assert_eq!(
            params.len(),
            self.m.len(),
            "optimiser built for another network"
        );
        let grad_norm = Self::grad_norm(params);
        if !grad_norm.is_finite() {
            tracing::warn!("non-finite gradient norm; step skipped");
            return StepInfo { grad_norm, lr };
        }
        let clip = if grad_norm > self.clip_norm {
            self.clip_norm / (grad_norm + 1e-6)
        } else {
            1.0
        };
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        for (k, p) in params.iter_mut().enumerate() {
            let decay = if p.decays() {
                1.0 - lr * self.weight_decay
            } else {
                1.0
            };
            let (w, g) = p.value_and_grad();
            let (m, v) = (&mut self.m[k], &mut self.v[k]);
            for i in 0..w.len() {
                let gi = g[i] * clip;
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                let mh = m[i] / bc1;
                let vh = v[i] / bc2;
                w[i] = w[i] * decay - lr * mh / (vh.sqrt() + eps);
            }
        }
        StepInfo { grad_norm, lr }
    }
}

#[cfg(test)]
#[allow(clippy::field_reassign_with_default, clippy::needless_range_loop)]
pub(crate) mod tests {
    use super::*;

    /// A stand-in tensor for optimiser tests.
    #[derive(Debug, Clone)]
    pub(crate) struct T {
        pub name: String,
        pub shape: Vec<usize>,
        pub data: Vec<f32>,
        pub grad: Vec<f32>,
    }
    impl TrainableParam for T {
        fn name(&self) -> &str {
            &self.name
        }
        fn shape(&self) -> &[usize] {
            &self.shape
        }
        fn value(&self) -> &[f32] {
            &self.data
        }
        fn grad(&self) -> &[f32] {
            &self.grad
        }
        fn value_and_grad(&mut self) -> (&mut [f32], &[f32]) {
            (&mut self.data, &self.grad)
        }
    }

    #[test]
    fn one_cycle_warms_up_then_anneals() {
        let cfg = TrainConfig::default();
        let s = OneCycle::new(&cfg, 1000);
        let lr0 = s.lr(0);
        assert!((lr0 - cfg.lr_max / cfg.div_factor).abs() < 1e-9);
        let peak = (0..1000).map(|i| s.lr(i)).fold(0.0f32, f32::max);
        assert!((peak - cfg.lr_max).abs() / cfg.lr_max < 1e-3);
        let end = s.lr(999);
        assert!((end - lr0 / cfg.final_div_factor).abs() < 1e-9, "{end}");
        assert!(s.lr(100) > s.lr(50) && s.lr(800) < s.lr(400));
    }

    #[test]
    fn adamw_minimises_a_quadratic_and_clips() {
        // f(w) = ½‖w − c‖², gradient w − c.
        let c = [3.0f32, -2.0, 0.5, 1.0];
        let mut ps = vec![T {
            name: "w".into(),
            shape: vec![2, 2],
            data: vec![0.0; 4],
            grad: vec![0.0; 4],
        }];
        let mut cfg = TrainConfig::default();
        cfg.weight_decay = 0.0;
        cfg.grad_clip_norm = 1.0;
        let mut opt = AdamW::new(&cfg, &ps);
        for _ in 0..2000 {
            for i in 0..4 {
                ps[0].grad[i] = ps[0].data[i] - c[i];
            }
            opt.update(&mut ps, 1e-2);
        }
        for i in 0..4 {
            assert!((ps[0].data[i] - c[i]).abs() < 1e-2, "{:?}", ps[0].data);
        }
        // Clipping: a huge gradient moves Adam by ~lr regardless; the reported norm is pre-clip.
        ps[0].grad = vec![1e6; 4];
        let info = opt.update(&mut ps, 1e-2);
        assert!((info.grad_norm - 2e6).abs() < 1.0);
        // Non-finite gradients skip the step.
        let before = ps[0].data.clone();
        ps[0].grad[0] = f32::NAN;
        let s = opt.step;
        opt.update(&mut ps, 1e-2);
        assert_eq!(ps[0].data, before);
        assert_eq!(opt.step, s);
    }

    #[test]
    fn weight_decay_shrinks_weights_not_biases() {
        let mut ps = vec![
            T {
                name: "w".into(),
                shape: vec![1, 1],
                data: vec![1.0],
                grad: vec![0.0],
            },
            T {
                name: "b".into(),
                shape: vec![1],
                data: vec![1.0],
                grad: vec![0.0],
            },
        ];
        let cfg = TrainConfig::default();
        let mut opt = AdamW::new(&cfg, &ps);
        opt.update(&mut ps, 0.1);
        assert!((ps[0].data[0] - (1.0 - 0.1 * 0.01)).abs() < 1e-6);
        assert_eq!(ps[1].data[0], 1.0);
    }
}
