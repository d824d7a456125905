//! The pure core of diverwatch, shared by training and serving: keypoint layouts, camera
//! model, time base, pseudo-IMU features, augmentation, the consistency check and the diver
//! state machine. No I/O, no async, no clocks: every function takes its inputs as arguments.

pub mod augment;
pub mod camera;
pub mod evidence;
pub mod imu;
pub mod layout;
pub mod limb_hold;
pub mod limits;
pub mod monitor;
pub mod norm;
pub mod stream_clock;
pub mod timebase;
pub mod window;
