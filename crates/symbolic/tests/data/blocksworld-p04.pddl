; The Sussman anomaly plus one block.
(define (problem blocks-4)
  (:domain blocks)
  (:objects a b c d)
  (:init (clear c) (clear b) (clear d) (ontable a) (ontable b) (ontable d) (on c a) (handempty))
  (:goal (and (on a b) (on b c) (on c d))))
