//! Stage 1: the SAF tactile encoder and reconstructor trained on single frames (paper, "Tactile Representation Pretraining").

mod config;
pub mod data;
pub mod eval;
mod train;

pub use config::{DataConfig, LoopConfig, LossConfig, ModelConfig, OutputConfig, Stage1Config};
pub use eval::{HeadError, LatentCheck, Stage1Eval, evaluate};
pub use train::{
    EvalLoss, RunOptions, Split, Stage1Report, StepOutput, checkpoint_appearance, held_out_loss, stage1_checkpoint,
    train, train_step, write_figures,
};
