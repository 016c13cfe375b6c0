//! Identification of drift fields from data (paper §2, Fig. 2).
//!
//! | module | what |
//! |---|---|
//! | [`kernel`] | Nadaraya–Watson kernel regression of the accelerations on the grid nodes, blended into the model prior where the data are sparse |

pub mod kernel;
