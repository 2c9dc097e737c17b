pub mod eval;
pub mod export;
pub mod model;
pub mod train;
