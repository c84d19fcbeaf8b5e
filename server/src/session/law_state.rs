//! A session's law and its state, and what its steps left: the last output and estimates
//! (kept without allocating, so that the wire result is built only when asked), the
//! counts, and the history.

use proto::{HistoryEntry, SessionConfig, StepResult};
use servo_law::proto_conversion::{self as conversion, Estimator};
use servo_law::{
    DepthEstimator, EstimatorOutcome, FrameTwist, LawError, ServoLaw, ServoState, StepOutput,
};

use super::history::{HistoryRing, Record};

#[derive(Debug)]
pub(super) struct LawState {
    law: ServoLaw,
    state: ServoState<Estimator>,
    last: Option<StepOutput>,
    /// The twist it sent, in the session's frame.
    last_sent: FrameTwist,
    last_inverse_depths: Vec<f64>,
    /// Their variances, NaN for a law that has none.
    last_variances: Vec<f64>,
    history: HistoryRing,
    pub(super) steps: u64,
    pub(super) rejected: u64,
}

impl LawState {
    pub(super) fn new(config: &SessionConfig) -> Result<Self, LawError> {
        let (law, state) = conversion::law_and_state(config)?;
        let n = config.points;
        Ok(Self {
            law,
            state,
            last: None,
            last_sent: FrameTwist {
                frame: config.twist_frame,
                linear: Default::default(),
                angular: Default::default(),
            },
            last_inverse_depths: vec![0.0; n],
            last_variances: vec![f64::NAN; n],
            history: HistoryRing::new(config.history, n),
            steps: 0,
            rejected: 0,
        })
    }

    /// One measurement through the law; `Ok` with whether the estimates changed. A refusal
    /// changes nothing but the count of refusals.
    pub(super) fn step(
        &mut self,
        id: &str,
        m: &proto::Measurement,
        interrupted: bool,
    ) -> Result<(StepResult, bool), LawError> {
        let (out, sent) = match conversion::step(&self.law, &mut self.state, m, interrupted) {
            Ok(stepped) => stepped,
            Err(e) => {
                self.rejected += 1;
                return Err(e);
            }
        };
        self.steps += 1;
        let estimates =
            self.state.estimator().is_some() && out.estimator != EstimatorOutcome::NotRun;
        let result = conversion::result_of(id, &out, &sent, &self.state);
        self.history.push(
            Record {
                seq: out.sequence,
                status: result.status,
                rms_px: out.error_rms,
                lyapunov: out.lyapunov,
                twist: result.twist,
            },
            self.state.inverse_depths(),
        );
        self.last = Some(out);
        self.last_sent = sent;
        self.last_inverse_depths
            .copy_from_slice(self.state.inverse_depths());
        let estimator = self.state.estimator();
        for (i, v) in self.last_variances.iter_mut().enumerate() {
            *v = estimator
                .and_then(|e| e.inverse_depth_variance(i))
                .unwrap_or(f64::NAN);
        }
        Ok((result, estimates))
    }

    pub(super) fn set_desired(&mut self, points: &[[f64; 2]]) -> Result<(), LawError> {
        Ok(self.law.set_desired(&mut self.state, points)?)
    }

    pub(super) fn reset(&mut self) {
        self.state.reset();
    }

    /// The law of `config`, which differs from this one in its camera only, over the same
    /// state: estimates, counts and history kept, the set-point converted anew, the image
    /// points forgotten. Checked whole before anything changes.
    pub(super) fn set_camera(&mut self, config: &SessionConfig) -> Result<(), LawError> {
        let (law, mut scratch) = conversion::law_and_state(config)?;
        if let Some(points) = &config.setpoint {
            law.set_desired(&mut scratch, points)?;
        }
        self.law = law;
        self.state.forget_points();
        if let Some(points) = &config.setpoint {
            self.law.set_desired(&mut self.state, points)?;
        }
        Ok(())
    }

    /// The robot went silent: the next step starts a new chain, and motion shaping ramps up
    /// from rest, where the robot's own watchdog will have stopped it.
    pub(super) fn interrupt(&mut self) {
        self.state.interrupt();
        self.state.assume_at_rest();
    }

    /// The current inverse depth estimates (`None` without an estimator).
    pub(super) fn estimates(&self) -> Option<&[f64]> {
        self.state.estimator().map(|e| e.inverse_depths())
    }

    /// Replaces the estimates (a restart, a takeover); `false` for a law without any.
    pub(super) fn restore(&mut self, inverse_depths: &[f64]) -> Result<bool, LawError> {
        match self.state.estimator_mut() {
            Some(e) => {
                e.restore(inverse_depths)?;
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// The depths the law uses now, m.
    pub(super) fn depths(&self) -> Vec<Option<f64>> {
        super::depths_of(self.state.inverse_depths())
    }

    /// The last step's result, built now.
    pub(super) fn last_result(&self, id: &str) -> Option<StepResult> {
        self.last.map(|o| {
            let variance = |i: usize| Some(self.last_variances[i]).filter(|v| !v.is_nan());
            let depths = conversion::depths_and_std(&self.last_inverse_depths, variance);
            conversion::step_result(id, &o, &self.last_sent, depths)
        })
    }

    pub(super) fn last(&self) -> Option<&StepOutput> {
        self.last.as_ref()
    }

    pub(super) fn history(&self, last: usize) -> Vec<HistoryEntry> {
        self.history.last(last)
    }

    /// For a recording that starts now: the estimates, when they are worth writing (the
    /// session has stepped, or they were restored), and the steps so far.
    pub(super) fn estimates_for_recording(&self, restored: bool) -> Option<(&[f64], u64)> {
        self.estimates()
            .filter(|_| self.steps > 0 || restored)
            .map(|e| (e, self.steps))
    }
}
