; The DPDL kitchen planning domain (Kase et al., ICRA 2020, Table I), as STRIPS with typing
; and negative preconditions, plus one extension:
;
;   :run-condition F   what must keep holding while the operator runs (the paper's "run
;                      conditions"). PDDL has no such key; an action without it uses its
;                      precondition. Planners that do not know the key (Fast Downward) are
;                      given the domain without it (`dpdl-arbiter plan --export-pddl`).
;
; The scene's things are domain constants: the two YCB objects and the drawer handle. That
; is what lets every operator that moves the arm delete *every* other arm location: STRIPS
; cannot quantify over objects, and an arm-location fact left behind (the arm still "around"
; the sugar box after it went to the can) would let a plan cage one object and grasp another.
;
; Arm locations, mutually exclusive (each arm-moving operator deletes all but the one it
; adds): arm-in-driving-posture, arm-in-front-of-drawer, (arm-in-approach-region ?x),
; arm-clear-above-counter, arm-over-drawer, arm-in-drawer. (arm-around ?x) is the cage
; relation between the fingers and a thing; it holds together with a location while a thing
; is held, and is deleted whenever the arm moves away from the thing.
;
; Predicates marked "observed" are computed by perception and logged in the data set but
; are not used by any operator. The geometric definitions (regions, distances,
; thresholds) of every predicate are written in crates/kitchen next to their
; implementation (simulator issue).

(define (domain kitchen)
  (:requirements :strips :typing :negative-preconditions)
  (:types item handle - graspable)
  (:constants
    sugar_box potted_meat_can - item
    drawer_handle - handle)

  (:predicates
    (gripper-open)                 ; the fingers are (nearly) fully open
    (arm-free)                     ; the gripper holds nothing
    (arm-moving)                   ; observed: the arm's joints are moving
    (arm-in-driving-posture)       ; location: the arm is folded in its safe, home-like posture
    (arm-above-counter)            ; observed: the hand is above the counter's surface area
    (arm-in-front-of-drawer)       ; location: the hand is in front of the drawer front, at handle height
    (arm-near-handle)              ; observed: the hand is within reach of the handle
    (arm-in-approach-region ?x - graspable) ; location: the hand is in the pre-grasp region of ?x
    (arm-around ?x - graspable)    ; the open or closing fingers surround ?x (caged)
    (arm-near ?o - item)           ; the hand is over ?o, from its pre-grasp region down to around it
    (arm-around-handle-loose)      ; observed: the fingers surround the handle but are misaligned
    (attached ?x - graspable)      ; ?x is held by the gripper (moves with the hand)
    (arm-clear-above-counter)      ; location: the hand is high above the counter, clear of everything
    (obj-clear-above-counter ?o - item) ; ?o is lifted clear above the counter
    (arm-over-drawer)              ; location: the hand is above the open drawer's volume
    (arm-in-drawer)                ; location: the hand is inside the drawer's volume
    (obj-over-drawer ?o - item)  ; ?o is above the drawer's volume
    (obj-in-drawer ?o - item)    ; ?o rests inside the drawer
    (obj-on-counter ?o - item)   ; ?o rests on the counter
    (obj-detected ?o - item)     ; observed: ?o is visible in the camera image
    (obj-tracked ?o - item)      ; observed: ?o's pose estimate is current
    (drawer-open)                  ; the drawer is pulled out far enough to put things in
    (drawer-closed)                ; the drawer is (nearly) shut
    (drawer-open-and-detached))    ; the drawer is open and the handle is not held

  ; Closes nothing, opens the fingers: for a free arm whose gripper is closed.
  (:action open-gripper
    :parameters ()
    :precondition (and (arm-free) (not (gripper-open)))
    :effect (gripper-open)
    :run-condition (arm-free))

  ; Moves the free arm (from wherever it is) in front of the drawer, opening the gripper.
  (:action approach-drawer
    :parameters ()
    :precondition (arm-free)
    :effect (and (arm-in-front-of-drawer) (arm-in-approach-region drawer_handle) (gripper-open)
                 (not (arm-in-driving-posture)) (not (arm-clear-above-counter))
                 (not (arm-over-drawer)) (not (arm-in-drawer))
                 (not (arm-in-approach-region sugar_box))
                 (not (arm-in-approach-region potted_meat_can))
                 (not (arm-around sugar_box)) (not (arm-around potted_meat_can))
                 (not (arm-around drawer_handle))
                 (not (arm-near sugar_box)) (not (arm-near potted_meat_can))))

  ; Brings the open fingers around the handle.
  (:action cage-handle
    :parameters ()
    :precondition (and (arm-in-approach-region drawer_handle) (arm-free) (gripper-open))
    :effect (and (arm-around drawer_handle)
                 (not (arm-in-approach-region drawer_handle)) (not (arm-in-front-of-drawer)))
    :run-condition (and (arm-free) (gripper-open)))

  ; Closes the fingers on the caged handle.
  (:action grasp-handle
    :parameters ()
    :precondition (and (arm-around drawer_handle) (arm-free) (gripper-open))
    :effect (and (attached drawer_handle) (not (arm-free)) (not (gripper-open)))
    :run-condition (arm-around drawer_handle))

  ; Pulls the held handle: the drawer slides open.
  (:action pull-drawer
    :parameters ()
    :precondition (and (attached drawer_handle) (drawer-closed))
    :effect (and (drawer-open) (not (drawer-closed)))
    :run-condition (attached drawer_handle))

  ; Lets go of the handle of the open drawer.
  (:action release-handle
    :parameters ()
    :precondition (and (attached drawer_handle) (drawer-open))
    :effect (and (arm-free) (gripper-open) (drawer-open-and-detached)
                 (not (attached drawer_handle)))
    :run-condition (drawer-open))

  ; Retreats the free arm to its driving posture.
  (:action back-off
    :parameters ()
    :precondition (and (arm-free) (gripper-open))
    :effect (and (arm-in-driving-posture)
                 (not (arm-in-front-of-drawer)) (not (arm-clear-above-counter))
                 (not (arm-over-drawer)) (not (arm-in-drawer))
                 (not (arm-in-approach-region drawer_handle))
                 (not (arm-in-approach-region sugar_box))
                 (not (arm-in-approach-region potted_meat_can))
                 (not (arm-around sugar_box)) (not (arm-around potted_meat_can))
                 (not (arm-around drawer_handle))
                 (not (arm-near sugar_box)) (not (arm-near potted_meat_can)))
    :run-condition (arm-free))

  ; Moves the free arm (from wherever it is) to the pre-grasp region of ?o on the counter,
  ; opening the gripper.
  (:action approach-obj
    :parameters (?o - item)
    :precondition (and (arm-free) (obj-on-counter ?o))
    :effect (and (not (arm-in-driving-posture)) (not (arm-in-front-of-drawer))
                 (not (arm-clear-above-counter)) (not (arm-over-drawer)) (not (arm-in-drawer))
                 (not (arm-in-approach-region drawer_handle))
                 (not (arm-in-approach-region sugar_box))
                 (not (arm-in-approach-region potted_meat_can))
                 (not (arm-around sugar_box)) (not (arm-around potted_meat_can))
                 (not (arm-around drawer_handle))
                 (not (arm-near sugar_box)) (not (arm-near potted_meat_can))
                 (arm-in-approach-region ?o) (arm-near ?o) (gripper-open)))

  ; The same for ?o lying in the open drawer.
  (:action approach-obj-in-drawer
    :parameters (?o - item)
    :precondition (and (arm-free) (obj-in-drawer ?o) (drawer-open))
    :effect (and (not (arm-in-driving-posture)) (not (arm-in-front-of-drawer))
                 (not (arm-clear-above-counter)) (not (arm-over-drawer)) (not (arm-in-drawer))
                 (not (arm-in-approach-region drawer_handle))
                 (not (arm-in-approach-region sugar_box))
                 (not (arm-in-approach-region potted_meat_can))
                 (not (arm-around sugar_box)) (not (arm-around potted_meat_can))
                 (not (arm-around drawer_handle))
                 (not (arm-near sugar_box)) (not (arm-near potted_meat_can))
                 (arm-in-approach-region ?o) (arm-near ?o) (gripper-open)))

  ; Brings the open fingers around ?o, which rests (on the counter or in the drawer). It
  ; runs only while the hand is still over ?o: an object taken away while it is caged (the
  ; paper's reactivity test) ends it, and the arbiter falls back to approaching again.
  (:action cage-obj
    :parameters (?o - item)
    :precondition (and (arm-in-approach-region ?o) (arm-free) (gripper-open)
                       (not (obj-clear-above-counter ?o)) (not (obj-over-drawer ?o)))
    :effect (and (arm-around ?o) (not (arm-in-approach-region ?o)))
    :run-condition (and (arm-free) (gripper-open) (arm-near ?o)
                        (not (obj-clear-above-counter ?o)) (not (obj-over-drawer ?o))))

  ; Closes the fingers on the caged ?o.
  (:action grasp-obj
    :parameters (?o - item)
    :precondition (and (arm-around ?o) (arm-free) (gripper-open)
                       (not (obj-clear-above-counter ?o)) (not (obj-over-drawer ?o)))
    :effect (and (attached ?o) (not (arm-free)) (not (gripper-open)))
    :run-condition (arm-around ?o))

  ; Lifts the held ?o clear above the counter (from the counter or out of the drawer).
  (:action lift-obj
    :parameters (?o - item)
    :precondition (and (attached ?o) (not (obj-clear-above-counter ?o)) (not (obj-over-drawer ?o)))
    :effect (and (obj-clear-above-counter ?o) (arm-clear-above-counter)
                 (not (obj-on-counter ?o)) (not (obj-in-drawer ?o)) (not (arm-in-drawer)))
    :run-condition (attached ?o))

  ; Sets the lifted ?o back down on the counter (not in the paper's list: without it a
  ; lifted object could only go into the drawer, and a task whose drawer is shut would
  ; have no way on).
  (:action place-obj-on-counter
    :parameters (?o - item)
    :precondition (and (attached ?o) (obj-clear-above-counter ?o))
    :effect (and (obj-on-counter ?o)
                 (not (obj-clear-above-counter ?o)) (not (arm-clear-above-counter)))
    :run-condition (attached ?o))

  ; Carries the held ?o over the open drawer.
  (:action move-obj-over-drawer
    :parameters (?o - item)
    :precondition (and (attached ?o) (obj-clear-above-counter ?o) (drawer-open))
    :effect (and (obj-over-drawer ?o) (arm-over-drawer)
                 (not (obj-clear-above-counter ?o)) (not (arm-clear-above-counter)))
    :run-condition (and (attached ?o) (drawer-open)))

  ; Lowers the held ?o into the open drawer.
  (:action lower-obj-into-drawer
    :parameters (?o - item)
    :precondition (and (attached ?o) (obj-over-drawer ?o) (drawer-open))
    :effect (and (obj-in-drawer ?o) (arm-in-drawer)
                 (not (obj-over-drawer ?o)) (not (arm-over-drawer)))
    :run-condition (and (attached ?o) (drawer-open)))

  ; Opens the fingers on the held ?o where it rests (in the drawer or on the counter).
  (:action release-obj
    :parameters (?o - item)
    :precondition (and (attached ?o) (not (obj-clear-above-counter ?o)) (not (obj-over-drawer ?o)))
    :effect (and (arm-free) (gripper-open) (not (attached ?o)))
    :run-condition (and (not (obj-clear-above-counter ?o)) (not (obj-over-drawer ?o))))

  ; Pushes the open drawer shut with the free hand, from in front of it.
  (:action push-drawer
    :parameters ()
    :precondition (and (arm-free) (drawer-open) (arm-in-front-of-drawer))
    :effect (and (drawer-closed) (not (drawer-open)) (not (drawer-open-and-detached)))
    :run-condition (arm-free)))
