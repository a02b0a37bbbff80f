//! Bad input of a subcommand: the edge crate's [`BadInput`] (exit status 2), named here so that
//! every subcommand says `crate::exit::BadInput`. The mapping itself lives in `galfenol-edge`.

pub use galfenol_edge::BadInput;
