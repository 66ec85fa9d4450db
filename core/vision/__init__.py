#: the image width the tabletop front end's pixel parameters are set for (Li et al.'s 320x240 cameras):
#: the hand tracker's sizes and gates, the objects' SIFT upsampling and NCC thresholds, the views' agreement
REFERENCE_WIDTH = 320
