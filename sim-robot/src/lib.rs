//! `sim-robot`: the paper's experiment as a program. A simulated PUMA 560 with a camera on
//! its wrist looks at a rigid object and servos through `servo-server`, talking to it only
//! through the `servo-client` library.
//!
//! - [`puma560`]: kinematics and limits; [`arm`]: the arm's own joint-velocity loop.
//! - [`camera`], [`noise`]: what the camera sees; [`frames`]: the frames it takes, when it
//!   sends images (`--camera images`).
//! - [`scenario`]: the experiment files; [`run`]: the loop; [`plot`]: the Fig. 2 picture.
//! - [`eval`]: every law on the same random starts, in process (`sim-robot eval`).

pub mod arm;
pub mod camera;
pub mod eval;
pub mod eval_frames;
pub mod frames;
pub mod noise;
pub mod plot;
pub mod puma560;
pub mod run;
pub mod scenario;
