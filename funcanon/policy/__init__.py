"""FuncDiffuser (the paper's component D): one object-centric diffusion policy for every verb, conditioned on the
relative pose of the actor's functional frame in the object's, both point clouds in their own frames with a
functional-mask channel, and the verb; it predicts the next poses of the actor's frame in the object's frame
with a gripper and a progress channel."""
